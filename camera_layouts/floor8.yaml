# 8 low cameras (0.35/0.5 m) on a 3.5 m ring tilted up at (0, 0, 0.9)
# (written by occlu.analysis.rig_sampling.write_presets)
version: 1
units: m
up_axis: Z
visibility: {min_cameras: 2, marker_diameter: 0.014}
cameras:
- name: cam01
  position: [3.2336, 1.3394, 0.35]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam02
  position: [1.3394, 3.2336, 0.5]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam03
  position: [-1.3394, 3.2336, 0.35]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam04
  position: [-3.2336, 1.3394, 0.5]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam05
  position: [-3.2336, -1.3394, 0.35]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam06
  position: [-1.3394, -3.2336, 0.5]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam07
  position: [1.3394, -3.2336, 0.35]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam08
  position: [3.2336, -1.3394, 0.5]
  look_at: [0.0, 0.0, 0.9]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
obstacles: []
