# Paper-sized preset: 64x64 depth stacks and Table I hyperparameters, for a GPU learner.
sim:
  image_size: 64
  depth_source: model
  frame_stack: 4
  max_episode_steps: 500
learner:
  variant: sesa
  lr: 3.0e-4
  gamma: 0.99
  tau: 5.0e-3
  log_std_min: -20.0
  log_std_max: 2.0
  batch_size: 128
  device: auto
replay:
  capacity: 100000
  expert_dir: data/expert-paper
expert:
  episodes: 200
  out: data/expert-paper
