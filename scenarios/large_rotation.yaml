# A large rotation about the optical axis: IBVS's straight-line feature paths make the
# camera retreat along its axis before it comes back (Chaumette's classic failure mode).
description: "IBVS with a 100 deg rotation about the optical axis: the camera retreats"
target:
  size_m: [0.14, 0.10, 0.08]
task:
  desired_q: [0.0, 0.6, -2.9, 0.0, -0.5, 1.5708]
  target_xyz_in_camera: [0.0, 0.0, 0.45]
  target_rpy_deg_in_camera: [10.0, -15.0, 20.0]
  initial_joint_offset: [0.0, 0.0, 0.0, 0.0, 0.0, 1.75]
controller:
  name: ibvs
  ibvs:
    gain: 2.0
  # The same lambda for the laws designed against the retreat (run.py versus --scenario
  # large_rotation --controllers ibvs,pbvs,ibvs2half,partitioned).
  pbvs:
    gain: 2.0
  ibvs2half:
    gain: 2.0
  partitioned:
    gain: 2.0
    rotation_gain: 2.0
    translation_gain: 2.0
duration_s: 6.0
