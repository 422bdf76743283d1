# Issue 14: the force-band reward with domain randomisation of the vial, the force sensor and the
# control latency, on Experiment II's widening curriculum. The ranges cover the issue's targets
# (radius 10-15 mm, height 50-65 mm, in rack or free) and a sensor and engine that differ from the
# simulation's; none of them is tuned by experiment yet (no run of this config is reported).
#   scrapelab train --config workflows/training/configs/force_band_randomised.yml --seeds 0 1 2 3 4 --out runs/force_dr
preset: cpu_force_band
algo: tqc
env_id: scrapelab/PandaInsertScrape-v0
steps: 16000
env_kwargs:
  randomisation:
    vial:
      inner_radius: [0.010, 0.015]
      height: [0.050, 0.065]
      free_probability: 0.5
      friction: [0.3, 0.6]
      mass: [0.010, 0.030]
      position_error: 0.002
    force_sensor: {noise_std: 0.3, bias: 1.0}
    action_delay: [0, 1]
curriculum:
  - name: top_of_vial
    start: {low: [0.0, 0.006, 0.050], high: [0.0, 0.006, 0.050]}
    max_steps: 3000
    promote_at: 0.9
  - name: halfway
    start: {low: [-0.010, -0.007, 0.060], high: [0.010, 0.013, 0.0675]}
    max_steps: 5000
    promote_at: 0.8
  - name: outside
    start: {low: [-0.02, -0.02, 0.070], high: [0.02, 0.02, 0.085]}
    max_steps: 8000
