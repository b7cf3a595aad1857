# The chapter's case study (same task as case_study.yaml) servoed by 2 1/2-D visual servoing
# (Malis, Chaumette & Boudet 1999): the rotation from the homography of the virtual plane
# through three marks, plus the extended image coordinates (x, y, log Z/Z*) of one reference mark.
description: "Case study with 2 1/2-D visual servoing (virtual-plane homography + one point)"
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
  name: ibvs2half
  ibvs2half:
    gain: 4.0
duration_s: 5.0
seed: 0
