# Training config of the shipped checkpoint controllers/ann/chapter.pt, the chapter's own network:
#   python run.py train --config scenarios/training/chapter.yaml --install controllers/ann/chapter.pt
# Loaded with pydrake.common.yaml.yaml_load_typed into experiments.training.train.TrainConfig.
# One four-layer tanh MLP (Fig. 5: input, two hidden layers, output) from the previous joint
# change, the feature error, the features and the joint angles to the joint change (Fig. 6),
# fitted by Eq. 38 on RIVES teacher patterns (controllers/ann/chapter.py, docs/ann.md).
description: "The chapter's network: (dq_prev, e, s, q) -> dq, trained on RIVES patterns (chapter.pt)"
scenario: rives          # base task and teacher gains (same task as case_study.yaml)
teacher: rives
form: chapter            # factored | chapter
patterns: 300            # teacher rollouts (tasks), seeded per task
steps: 120               # frames per rollout
ranges:
  posture_range_rad: [0.30, 0.20, 0.20, 0.30, 0.25, 0.30]   # q* - q*_case, uniform
  target_xyz_range_m: [0.03, 0.03, 0.05]                     # target in the desired camera
  target_rpy_range_deg: [10.0, 10.0, 15.0]
  displacement_rad: [0.06, 0.07, 0.06, 0.14, 0.12, 0.40]     # start q0 - q*, uniform
noise: 0.3               # DART: noise on the teacher's executed command (relative to ||qdot||)
noise_fraction: 0.5      # of the teacher rollouts
networks:
  hidden: [128, 128]     # the two hidden layers of Fig. 5
  activation: tanh
  epochs: 60
  batch_size: 512
  lr: 3.0e-3
  lr_min: 1.0e-5
optim:
  val_fraction: 0.1      # of the tasks (fold = the task's own seeded draw, fixed per task)
  dtype: float32
seed: 0
workers: 2
out_dir: out/train_chapter
