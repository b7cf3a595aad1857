# The chapter's case study (same task as case_study.yaml) servoed by position-based visual
# servoing (Chaumette & Hutchinson 2006, Part I, Sec. IV): the target pose is estimated from
# the image each frame (PnP on the 8 known marks, warm-started from the previous frame), and
# the camera moves on a straight line to the goal while theta u decays exponentially.
description: "Case study with PBVS (pose by PnP on the marks; features c*t_c and theta u)"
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
  name: pbvs
  pbvs:
    gain: 4.0
    pose: estimated
    max_rms_px: 20.0
duration_s: 5.0
seed: 0
