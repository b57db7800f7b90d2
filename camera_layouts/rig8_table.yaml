# rig8 with a 1.2 x 0.8 x 0.75 m table (solid box) beside the centre as an obstacle
# (written by occlu.analysis.rig_sampling.write_presets)
version: 1
units: m
up_axis: Z
visibility: {min_cameras: 2, marker_diameter: 0.014}
cameras:
- name: cam01
  position: [4.0, 0.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam02
  position: [2.8284, 2.8284, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam03
  position: [0.0, 4.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam04
  position: [-2.8284, 2.8284, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam05
  position: [-4.0, 0.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam06
  position: [-2.8284, -2.8284, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam07
  position: [-0.0, -4.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam08
  position: [2.8284, -2.8284, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
obstacles:
- type: box
  center: [1.0, 0.6, 0.375]
  size: [1.2, 0.8, 0.75]
