# Training config of the shipped checkpoint controllers/ann/default.pt:
#   python run.py train --install
# Loaded with pydrake.common.yaml.yaml_load_typed into experiments.training.train.TrainConfig.
# Gain networks (controllers/ann/network.py, docs/ann.md) for J_C^-1 and the image-side
# pseudo-inverses, multiplied with the analytic task errors (controllers/ann/law.py); no DAgger
# (the labels are analytic functions of each network's own inputs).
description: "RIVES-taught neural servo (gain networks) around the chapter's case study (the shipped default.pt)"
scenario: rives          # base task and teacher gains (same task as case_study.yaml)
teacher: rives           # rives | ibvs | pbvs | ibvs2half | partitioned (controllers/ann/teachers.py)
patterns: 300            # teacher rollouts (tasks), seeded per task: states for the image networks
steps: 120               # frames per rollout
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
out_dir: out/train
