# Hyperparameter presets, in the layout of rl-baselines3-zoo's hyperparams files: a name, then the
# run's settings. `scrapelab train --preset NAME` picks one; a config file (`--config FILE`) may
# override any field. Environment-specific values (curricula) live in the config files.

# The paper's table: 3 hidden layers of 512, ReLU, learning rate 1e-3, replay buffer 10k, batch
# 2048; the rest as rl-baselines3-zoo's TQC/SAC + HER settings for the Panda tasks.
paper:
  hyperparams:
    net_arch: [512, 512, 512]
    activation: relu
    learning_rate: 1.0e-3
    buffer_size: 10000
    batch_size: 2048
    gamma: 0.95
    tau: 0.05
    learning_starts: 1000
    train_freq: 1
    gradient_steps: 1
    n_sampled_goal: 4
    goal_selection_strategy: future
  eval:
    every: 2000
    episodes: 20

# Tuned for a 2-core machine without GPU (see docs/results.md for what was tried and measured).
cpu:
  hyperparams:
    net_arch: [64, 64]
    activation: relu
    learning_rate: 1.0e-3
    buffer_size: 100000
    batch_size: 256
    gamma: 0.95
    tau: 0.05
    learning_starts: 500
    train_freq: 1
    gradient_steps: 1
    n_sampled_goal: 4
    goal_selection_strategy: future
    n_quantiles: 25
  eval:
    every: 1000
    episodes: 20

# The cpu preset with the force-band reward variant (issue 14): R = the paper's reward + R_force, which
# keeps the contact force in a working band (2 N normal .. 10 N total, 20 N limit; the reasoning is in
# ForceBandSpec, workflows/envs/config.py). Its band and weights are first-principles choices, not yet
# tuned by training experiments. A run's env_kwargs are merged over these field by field.
cpu_force_band:
  hyperparams:
    net_arch: [64, 64]
    activation: relu
    learning_rate: 1.0e-3
    buffer_size: 100000
    batch_size: 256
    gamma: 0.95
    tau: 0.05
    learning_starts: 500
    train_freq: 1
    gradient_steps: 1
    n_sampled_goal: 4
    goal_selection_strategy: future
    n_quantiles: 25
  eval:
    every: 1000
    episodes: 20
  env_kwargs:
    reward: {variant: force_band}
