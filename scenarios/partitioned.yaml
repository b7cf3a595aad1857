# The chapter's case study (same task as case_study.yaml) servoed by XY/Z-partitioned IBVS
# (Corke & Hutchinson 2001): the optical-axis rotation and translation follow a segment's image
# angle and the square root of the marks' image area; the other four components come from the
# point features.
description: "Case study with partitioned IBVS (z rotation and z translation decoupled)"
camera:
  fx: 800.0
  fy: 800.0
  cx: 320.0
  cy: 240.0
  width: 640
  height: 480
  rate_hz: 50.0
target:
  size_m: [0.14, 0.10, 0.08]
  motion: static
task:
  desired_q: [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708]
  target_xyz_in_camera: [0.0, 0.0, 0.45]
  target_rpy_deg_in_camera: [10.0, -15.0, 20.0]
  initial_joint_offset: [-0.04, 0.05, -0.04, 0.10, 0.08, 0.30]
controller:
  name: partitioned
  partitioned:
    gain: 4.0
    rotation_gain: 4.0
    translation_gain: 2.0
duration_s: 5.0
seed: 0
