"""Training: TQC and SAC with hindsight experience replay, curricula, experiments over seeds."""
