# The SESA-SAC ingredients removed one at a time (docs/LEARNER.md "Ablation switches"): each variant is
# the full sesa network less one part, on the default preset, 100,000 env steps, 3 seeds.
# `sesa study run deploy/studies/ablation.yaml`; results: docs/studies/ablation/.
name: ablation
preset: default
env_steps: 100000
seeds: [0, 1, 2]
overrides: [learner.policy_average=0]  # its finished runs' policies are their last weights
variants:
  sesa: [learner.variant=sesa]
  no_shared_encoder: [learner.variant=sesa, learner.shared_encoder=false]
  no_cwsa: [learner.variant=sesa, learner.cwsa=false]
  no_output_layernorm: [learner.variant=sesa, learner.output_layernorm=false]
  no_pos_fc: [learner.variant=sesa, learner.pos_fc=false]
# sesa is the default preset as it is, which is the winning study's mem24_prox03_bc4: its finished runs
# stand in for sesa's where this study has none of its own (`reuse`)
reuse:
  sesa: winning/mem24_prox03_bc4
