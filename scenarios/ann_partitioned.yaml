# The chapter's case study servoed by the network taught by partitioned IBVS (run.py train --config
# scenarios/training/partitioned.yaml --install controllers/ann/partitioned_taught.pt makes the checkpoint).
# It servoes from a displaced posture back to the desired view of 8 marks near a box's corners.
description: "Case study with the partitioned-IBVS-taught neural servo (controllers/ann/partitioned_taught.pt)"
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
  name: ann
  ann:
    checkpoint: controllers/ann/partitioned_taught.pt
    ood_margin: 0.05            # an input beyond its training box by 5 % of its span: flagged
    on_out_of_distribution: continue   # continue | teacher (the analytic law) | stop
    newton_steps: 1             # Newton steps on the joint network's map with the forward J_C
duration_s: 5.0
seed: 0
