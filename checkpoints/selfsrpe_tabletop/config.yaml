seed: 0
model:
  observed_points: 256
  prior_points: 256
  shape_points: 256
  fast_steps: 10
  pairing: all
  selection_points: 64
  encoder:
    channels: 32
    radii:
    - 0.35
    - 0.5
    - 0.75
    - 1.1
    neighbours: 16
    kernel_points: 8
    seed_neighbours: 8
    embedding_neighbours: 12
    attention_heads: 4
    group_neighbours: 12
    latent_channels: 64
    head_channels: 64
    colour_channels: 0
  denoiser:
    channels: 32
    radii:
    - 0.2
    - 0.3
    - 0.45
    - 0.7
    neighbours: 16
    kernel_points: 6
    time_channels: 32
    time_frequency_base: 100.0
    downsampling: fps
    prior_offsets: 0
    shape_space: deformation
    deformation_scale: 0.025
  diffusion:
    num_steps: 100
    beta_start: 0.0001
    beta_end: 0.05
  ablation:
    radial_kernel_layer: true
    scale_invariant_layer: true
    group_layer: true
    se3_block: true
    seed_points: true
    sampling: shape_guided
    zero_convolution: true
    trainable_copy: true
    latent_condition: true
  score:
    kind: visible
    truncation: 0.5
    grid_cells: 14
    depth_tolerance: 0.06
    upright_weight: 0.5
    shape_weight: 0.25
  refinement:
    steps: 40
    top_k: 4
    learning_rate: 0.05
    refine_scale: true
    distinct_poses: true
    yaw_candidates: 6
  pose_shape: prior
  polish_iterations: 20
  ray_alignment: true
  table_contact: true
  silhouette_width:
  - bottle
  - can
pretrain:
  steps: 1000
  learning_rate: 0.001
  warmup_steps: 50
  losses:
    diffusion: 1.0
    render_pose: 1.0
    observed_score: 0.5
refine:
  steps: 400
  learning_rate: 0.0005
  warmup_steps: 20
  losses:
    diffusion: 1.0
    render_pose: 1.0
    observed_score: 0.5
render:
  upright_fraction: 0.9
  tilt_deg: 4.0
  stretch:
  - 0.8
  - 1.25
  depth_noise: 0.002
  outlier_fraction: 0.03
  outlier_depth: 0.05
  grid_cells: 40
  depth_tolerance: 0.02
observed_per_step: 6
rendered_per_step: 6
assign_angle_deg: 40.0
score_points: 96
shape_fit_bounds:
- 0.9
- 1.1
gradient_clip: 1.0
checkpoint_every: 100
log_every: 10
threads: 1
