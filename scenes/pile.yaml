# Objects in random orientations dropped from height onto a small area: a heap.
name: pile
description: 4-8 objects in random orientations dropped into a pile
objects:
  count: [4, 8]
  categories: [bottle, bowl, camera, can, laptop, mug]
placement:
  mode: pile
  region_half_extents: [0.15, 0.15]
  drop_height: [0.05, 0.15]
  upright: false
  min_gap: 0.01
physics:
  max_steps: 4800
camera:
  distance: [0.6, 0.9]
  elevation_deg: [40, 75]
sensor:
  depth_model: kinect
