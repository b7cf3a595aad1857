"""The one task sampler: random tasks around a scenario's, for training, evaluation and
Monte Carlo.

A task is drawn as four seeded uniform draws, in this order: the desired posture
q* = q*_base + U(-1, 1) posture_range_rad, the target's position and orientation in the
desired camera frame, and the start displacement q0 - q* = U(-1, 1) displacement_rad (times a
scale). Units: rad, m, deg. Training patterns (experiments.training.patterns.sample_task) and
Monte Carlo trials (experiments.montecarlo.trials.draw_trial_scenario) both draw through
`draw_task_values`; each then applies its own acceptance rule.
"""

# No `from __future__ import annotations`: yaml_load_typed reads TaskRanges' field types.
from dataclasses import dataclass, field

import numpy as np

from simulation.scenario import TaskParams

LIMIT_MARGIN_RAD = 0.1  # drawn postures stay this far inside the joint limits


@dataclass
class TaskRanges:
    """Half-widths of the uniform ranges tasks are drawn from, around the base scenario."""

    posture_range_rad: list[float] = field(
        default_factory=lambda: [0.30, 0.20, 0.20, 0.30, 0.25, 0.30])  # q* - q*_base
    target_xyz_range_m: list[float] = field(default_factory=lambda: [0.03, 0.03, 0.05])
    target_rpy_range_deg: list[float] = field(default_factory=lambda: [10.0, 10.0, 15.0])
    displacement_rad: list[float] = field(
        default_factory=lambda: [0.06, 0.07, 0.06, 0.14, 0.12, 0.40])  # q0 - q*

    def check(self, source: str) -> None:
        for name, n in (("posture_range_rad", 6), ("target_xyz_range_m", 3),
                        ("target_rpy_range_deg", 3), ("displacement_rad", 6)):
            v = getattr(self, name)
            if len(v) != n or not all(np.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"{source}: ranges.{name} must be {n} non-negative numbers, "
                                 f"got {v}")


# Monte Carlo's trial family: wider postures and target poses than the training ranges.
MONTECARLO_RANGES = TaskRanges(
    posture_range_rad=[0.30, 0.15, 0.15, 0.30, 0.25, 0.50],
    target_xyz_range_m=[0.04, 0.03, 0.08],
    target_rpy_range_deg=[12.0, 12.0, 25.0],
    # the case study's start offset is (-.04, .05, -.04, .1, .08, .3)
    displacement_rad=[0.06, 0.06, 0.06, 0.15, 0.12, 0.35],
)


@dataclass
class TaskDraw:
    q_desired: np.ndarray  # (6,) rad, before any clipping
    target_xyz: np.ndarray  # (3,) m, target position in the desired camera frame
    target_rpy_deg: np.ndarray  # (3,) deg
    unit: np.ndarray  # (6,) U(-1, 1), the start displacement per unit of displacement_rad

    def displacement(self, ranges: TaskRanges, scale: float = 1.0) -> np.ndarray:
        """q0 - q* (6,) rad."""
        return self.unit * np.asarray(ranges.displacement_rad) * scale


def draw_task_values(task: TaskParams, ranges: TaskRanges,
                     rng: np.random.Generator) -> TaskDraw:
    """The four draws of one task around `task` (the base scenario's task section)."""
    q_des = np.asarray(task.desired_q, float) + rng.uniform(-1, 1, 6) * ranges.posture_range_rad
    xyz = (np.asarray(task.target_xyz_in_camera, float)
           + rng.uniform(-1, 1, 3) * ranges.target_xyz_range_m)
    rpy = (np.asarray(task.target_rpy_deg_in_camera, float)
           + rng.uniform(-1, 1, 3) * ranges.target_rpy_range_deg)
    return TaskDraw(q_des, xyz, rpy, rng.uniform(-1, 1, 6))
