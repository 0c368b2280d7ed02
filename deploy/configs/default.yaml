# Default preset: CPU-sized, learns on one 2-core machine (`sesa train` with no flags).
run:
  name: default
sim:
  image_size: 32
  depth_source: model        # the paper's setting: the policy sees the depth model's maps (oracle = ablation)
expert:
  out: data/expert-default
learner:                     # CPU-sized networks (paper sizes: `--preset paper`)
  conv_channels: 16
  hidden_1: 256
  hidden_2: 256
  batch_size: 64
  publish_every: 50
  checkpoint_every: 500
replay:
  expert_dir: data/expert-default
  min_size: 500
  samples_per_insert: 32     # ~0.5 updates per env step at batch 64: the learner sets the pace
  error_buffer: 2000
actor:
  actors: 2
  envs_per_actor: 1
train:
  total_env_steps: 0
  max_minutes: 60
