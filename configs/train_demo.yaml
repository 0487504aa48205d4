# A short run for scripts/demo.sh: a few minutes on 2 cores, enough to see the losses fall.
seed: 0
model:
  score: {kind: visible, truncation: 0.5, grid_cells: 14, depth_tolerance: 0.06, upright_weight: 0.5}
pretrain: {steps: 80, learning_rate: 0.001, warmup_steps: 10}
refine: {steps: 40, learning_rate: 0.0005, warmup_steps: 5}
observed_per_step: 6
rendered_per_step: 6
checkpoint_every: 40
log_every: 5
