# Training config of a PBVS-taught network (measured in docs/ann.md, not shipped):
#   python run.py train --config scenarios/training/pbvs.yaml
# Loaded with pydrake.common.yaml.yaml_load_typed into experiments.training.train.TrainConfig.
# PBVS declares one inverse map, J_C^-1 (controllers/ann/teachers.py): its twist -lambda (c*t_c
# in C, theta u) from the PnP pose is all analytic, so the only network is the joint one; the
# image-side keys below are unused.
description: "PBVS-taught neural servo (one gain network, J_C^-1: PBVS applies no other inverse) around the chapter's case study"
scenario: pbvs           # base task (the case study's) and teacher gains (controller.pbvs)
teacher: pbvs            # rives | ibvs | pbvs | ibvs2half | partitioned (controllers/ann/teachers.py)
patterns: 600            # teacher rollouts (tasks), seeded per task: states for the image networks
steps: 40                # frames per rollout (more distinct tasks, shorter rollouts)
ranges:
  posture_range_rad: [0.30, 0.20, 0.20, 0.30, 0.25, 0.30]   # q* - q*_case, uniform
  target_xyz_range_m: [0.03, 0.03, 0.05]                     # target in the desired camera
  target_rpy_range_deg: [10.0, 10.0, 15.0]
  displacement_rad: [0.06, 0.07, 0.06, 0.14, 0.12, 0.40]     # start q0 - q*, uniform
noise: 0.3               # DART: noise on the teacher's executed command (relative to ||qdot||)
noise_fraction: 0.5      # of the teacher rollouts
networks:
  hidden: [128, 128]         # image (and trans) networks
  joint_hidden: [256, 256]   # J_C^-1 network (input: sin, cos of q2..q6)
  activation: tanh
  joint_samples: 150000      # uniform postures in the joint box (cheap analytic labels)
  joint_box_scale: 1.5       # box = q*_case +- (posture range + 1.5 x displacement)
  joint_roll_analytic: true  # joint network on q2..q5; the wrist roll q6 exactly (wrist_roll_map)
  state_jitter_px: 0.5       # pixel jitter of the augmented state copies
  augment: 2                 # jittered copies per recorded state
  dropout_fraction: 0.3      # image network: share of copies with 1-2 marks hidden
  epochs: 60
  joint_epochs: 40
  batch_size: 512
  lr: 3.0e-3
  lr_min: 1.0e-5
optim:
  val_fraction: 0.1      # of the tasks (fold = the task's own seeded draw, fixed per task)
  dtype: float32
seed: 0
workers: 2
out_dir: out/train_pbvs
