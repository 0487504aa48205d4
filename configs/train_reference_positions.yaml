# The reference run before the deformation shape space (2026-12-17): the shape diffusion on point
# positions, as the paper's equations write it; out/ref_sw025, shipped until the deformation run
# replaced it. Kept to reproduce the earlier figures (README, docs/training.md).
# The reference run of scripts/train_reference.sh (docs/training.md): 1400 steps of 12 instances.
# score.shape_weight 0.25 and the inference settings (pose_shape, refinement) are those of the
# shipped checkpoint, which was trained with this file at threads: 2 (one run alone); polish_iterations
# (rotation-locked ICP of scale and translation after selection, inference only) was added to the
# shipped checkpoint afterwards (scripts/ship_checkpoint.py --polish-iterations 20), and so were the
# refinement's distinct_poses and yaw_candidates (--distinct-poses --yaw-candidates 6), and
# ray_alignment (the translation moved along the camera ray to centre the depth noise; --ray-alignment),
# table_contact (upright boxes stretched down to the table at z = 0; --table-contact) and silhouette_width
# (bottles and cans as wide as their outline; --silhouette-width bottle can).
seed: 0
model:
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
observed_per_step: 6
rendered_per_step: 6
score_points: 96
checkpoint_every: 100
log_every: 10
threads: 1
