# A self-supervised model for the pile recipe (objects lying at random), trained on unlabeled pile
# scenes only (data/train_pile: 240 kinect scenes, seed 8101; scripts/train_pile.sh). Everything is
# configs/train_reference.yaml's except what assumes upright objects: the self-renders get uniformly
# random rotations (render.upright_fraction 0) and the pose score has no upright term
# (model.score.upright_weight 0), in training and, saved with the checkpoint, at inference.
seed: 0
model:
  denoiser: {shape_space: deformation}
  score: {kind: visible, truncation: 0.5, grid_cells: 14, depth_tolerance: 0.06, upright_weight: 0.0, shape_weight: 0.25}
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
  upright_fraction: 0.0
shape_fit_bounds: [0.9, 1.1]
observed_per_step: 6
rendered_per_step: 6
score_points: 96
checkpoint_every: 100
log_every: 10
threads: 1
