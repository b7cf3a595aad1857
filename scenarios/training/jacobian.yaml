# Jacobian-distillation trial (NOT the shipped checkpoint; see docs/ann.md, "Jacobian distillation"):
#   python run.py train --config scenarios/training/jacobian.yaml
# Loaded with pydrake.common.yaml.yaml_load_typed into experiments.training.train.TrainConfig.
description: "Jacobian distillation trial (docs/ann.md): structured form, dq + teacher local-map loss"
scenario: rives          # base task and teacher gains (same task as case_study.yaml)
teacher: rives           # rives | ibvs
patterns: 300            # teacher rollouts (tasks), seeded per task
steps: 150               # frames per rollout (RIVES needs ~120 to finish)
ranges:
  posture_range_rad: [0.30, 0.20, 0.20, 0.30, 0.25, 0.30]   # q* - q*_case, uniform
  target_xyz_range_m: [0.03, 0.03, 0.05]                     # target in the desired camera
  target_rpy_range_deg: [10.0, 10.0, 15.0]
  displacement_rad: [0.06, 0.07, 0.06, 0.14, 0.12, 0.40]     # start q0 - q*, uniform
noise: 0.3               # DART: noise on the teacher's executed command (relative to ||qdot||)
noise_fraction: 0.5      # of the teacher rollouts
jacobian_weight: 1.0      # weight of the gain-matrix term (0 = dq only, the default)
jacobian_every: 16       # frames between finite-difference teacher maps (32 law calls each)
dagger_rounds: 2
dagger_patterns: 100
forms: [structured]
form: structured
network:
  hidden: [128, 128]
  activation: tanh
  direct_layout: [dq_prev, e, s, q]
  structured_layout: [dq_prev, e_dir, e_norm, s, q]
optim:
  epochs: 40
  dagger_epochs: 15
  batch_size: 1024
  lr: 3.0e-3
  lr_min: 3.0e-5
  patience: 20
  val_fraction: 0.1
  threads: 2
  dtype: float32
seed: 0
workers: 2
out_dir: out/train_jacobian
