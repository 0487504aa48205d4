# One object, clean depth: for debugging an estimator on the easiest possible input.
name: single
description: one upright object of any category, clean depth
objects:
  count: [1, 1]
placement:
  mode: scatter
  region_half_extents: [0.05, 0.05]
camera:
  distance: [0.5, 0.7]
  elevation_deg: [30, 60]
  look_at_jitter: 0.0
sensor:
  depth_model: clean
