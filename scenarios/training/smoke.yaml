# Tiny training config for smoke runs (seconds): python run.py train --config scenarios/training/smoke.yaml
# Not a shipped checkpoint's config (those are default.yaml, ibvs.yaml, chapter.yaml and
# partitioned.yaml). Any law teaches: --teacher rives|ibvs|pbvs|ibvs2half|partitioned.
# Loaded with pydrake.common.yaml.yaml_load_typed into experiments.training.train.TrainConfig.
description: "Tiny config for smoke tests"
scenario: rives          # base task and teacher gains (same task as case_study.yaml)
teacher: rives           # rives | ibvs | pbvs | ibvs2half | partitioned (controllers/ann/teachers.py)
patterns: 12
steps: 60
ranges:
  posture_range_rad: [0.30, 0.20, 0.20, 0.30, 0.25, 0.30]   # q* - q*_case, uniform
  target_xyz_range_m: [0.03, 0.03, 0.05]                     # target in the desired camera
  target_rpy_range_deg: [10.0, 10.0, 15.0]
  displacement_rad: [0.06, 0.07, 0.06, 0.14, 0.12, 0.40]     # start q0 - q*, uniform
networks:
  hidden: [32, 32]
  joint_hidden: [32, 32]
  joint_samples: 2000
  epochs: 3
  joint_epochs: 3
optim:
  val_fraction: 0.2
  dtype: float32
seed: 0
workers: 2
out_dir: out/train_small
