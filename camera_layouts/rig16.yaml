# 16 cameras on a 4 m ring at 2.2/2.9 m, looking at (0, 0, 1); 6 x 6 m volume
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
  position: [3.6955, 1.5307, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam03
  position: [2.8284, 2.8284, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam04
  position: [1.5307, 3.6955, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam05
  position: [0.0, 4.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam06
  position: [-1.5307, 3.6955, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam07
  position: [-2.8284, 2.8284, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam08
  position: [-3.6955, 1.5307, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam09
  position: [-4.0, 0.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam10
  position: [-3.6955, -1.5307, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam11
  position: [-2.8284, -2.8284, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam12
  position: [-1.5307, -3.6955, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam13
  position: [-0.0, -4.0, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam14
  position: [1.5307, -3.6955, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam15
  position: [2.8284, -2.8284, 2.2]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
- name: cam16
  position: [3.6955, -1.5307, 2.9]
  look_at: [0.0, 0.0, 1.0]
  up: [0, 0, 1]
  resolution: [2048, 1536]
  fov_deg: {horizontal: 70.0}
  range: {near: 0.3, far: 12.0}
  min_marker_px: 2.0
obstacles: []
