# The reference run of scripts/train_reference.sh (docs/training.md): 1400 steps of 12 instances.
# The shipped checkpoint (out/ref_def, 2026-12-17) was trained with this file, one thread, beside the
# supervised reference. Its shape diffusion runs in the deformation space (denoiser.shape_space, ours,
# docs/training.md "The deformation shape space"), and the refine phase's observed shape targets are
# fitted within a 0.9-1.1 stretch (shape_fit_bounds). The inference settings (score, pose_shape,
# refinement, polish_iterations, ray_alignment, table_contact, silhouette_width) are those chosen on
# the validation sets for the positions-space model (configs/train_reference_positions.yaml, whose
# comment says how each was added).
seed: 0
model:
  denoiser: {shape_space: deformation}
  score: {kind: visible, truncation: 0.5, grid_cells: 14, depth_tolerance: 0.06, upright_weight: 0.5, shape_weight: 0.25}
  pose_shape: prior
  refinement: {steps: 40, learning_rate: 0.05, distinct_poses: true, yaw_candidates: 6}
  polish_iterations: 20
  ray_alignment: true
  table_contact: true
  silhouette_width: [bottle, can]
pretrain:
  steps: 1000
  learning_rate: 0.001
  warmup_steps: 50
  losses: {diffusion: 1.0, render_pose: 1.0, observed_score: 0.5}
refine:
  steps: 400
  learning_rate: 0.0005
  warmup_steps: 20
  losses: {diffusion: 1.0, render_pose: 1.0, observed_score: 0.5}
render:
  upright_fraction: 0.9
shape_fit_bounds: [0.9, 1.1]
observed_per_step: 6
rendered_per_step: 6
score_points: 96
checkpoint_every: 100
log_every: 10
threads: 1
