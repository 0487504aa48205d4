# The default recipe: 3-8 objects of mixed categories standing on a table, seen from above
# at REAL275-like distances. Copy this file and edit it; unknown keys are rejected.
name: tabletop
description: 3-8 upright objects of the six NOCS categories scattered on a table
objects:
  count: [3, 8]
  categories: [bottle, bowl, camera, can, laptop, mug]
assets:
  source: procedural
  instances_per_category: 16
placement:
  mode: scatter
  region_half_extents: [0.35, 0.27]
  drop_height: [0.005, 0.03]
  upright: true
camera:
  views: 1
  distance: [0.6, 1.0]
  elevation_deg: [30, 70]
  azimuth_deg: [0, 360]
  look_at_jitter: 0.05
sensor:
  depth_model: clean
observation:
  points_per_instance: 1024
  min_visible_pixels: 150
