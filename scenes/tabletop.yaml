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
appearance:
  # Colour: view_{v}/rgb and view_{v}/point_rgb (simgen.appearance). Drawn from a stream of its
  # own, so depth, points and ground truth are the same with enabled: false.
  enabled: true
  objects: {hue: [0.0, 1.0], saturation: [0.25, 0.9], value: [0.25, 0.95]}
  textures: {none: 0.4, stripes: 0.2, checker: 0.2, noise: 0.2}
  texture_scale: [3.0, 10.0]
  use_mesh_colours: true
  table: {hue: [0.05, 0.12], saturation: [0.15, 0.5], value: [0.35, 0.8]}
  floor: {hue: [0.0, 1.0], saturation: [0.0, 0.2], value: [0.15, 0.45]}
  lights: {count: [1, 3], elevation_deg: [25, 85], azimuth_deg: [0, 360], intensity: [0.3, 0.7], ambient: [0.15, 0.35]}
