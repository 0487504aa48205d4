# Objects standing upright and side by side, touching or nearly: heavy mutual occlusion.
name: packed
description: 6-10 upright objects packed tightly in the middle of the table
objects:
  count: [6, 10]
  categories: [bottle, bowl, camera, can, laptop, mug]
placement:
  mode: packed
  region_half_extents: [0.4, 0.32]
  drop_height: [0.002, 0.01]
  min_gap: 0.004
camera:
  distance: [0.6, 0.9]
  elevation_deg: [35, 65]
sensor:
  depth_model: kinect
  mask_noise_max_pixels: 2
