"""Drawing trials: the random task of trial i around the scenario's, and its fault levels.

Trial i draws from `np.random.default_rng([seed, stream, i])` (streams TASK, FAULT, MOTION):
the same trial index gives the same task for every controller and sweep point (common random
numbers) and for any backend or worker count.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from common import seeds
from experiments.sampling import LIMIT_MARGIN_RAD, TaskRanges, draw_task_values
from simulation.scenario import Scenario, ScenarioError, validate

# Keys a scalar sweep / --set value gives a Monte Carlo meaning to (see the package docstring).
INTRINSICS_KEY = "faults.intrinsics_error"
SPEED_KEY = "target.speed_mps"
TASK_STREAM = seeds.MONTECARLO_TASK_STREAM  # [seed, TASK_STREAM, i] for the task, and
FAULT_STREAM = seeds.MONTECARLO_FAULT_STREAM  # likewise the faults and the target motion
MOTION_STREAM = seeds.MONTECARLO_MOTION_STREAM  # (common.seeds.montecarlo_trial)
MAX_DRAWS = 200  # attempts to draw a trial whose desired and start views see every mark


@dataclass
class Config:
    """One point of the evaluation: a scenario and its Monte Carlo fault levels."""

    label: str
    scenario: Scenario
    intrinsics_level: float | None = None  # +- this fraction on fx, fy, cx, cy (random signs)
    speed_mps: float | None = None  # linear target motion at this speed (random direction)
    sweep_key: str = ""
    sweep_value: object = None
    overrides: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Job:
    config_index: int
    controller: str
    trial: int
    config: Config
    family: TaskRanges
    seed: int
    stop_after_converged_s: float | None  # None: no early stop (run to the duration)
    kinematic: bool

    @property
    def id(self) -> str:
        """The trial's key in trials.jsonl; its draws come from (seed, trial) alone."""
        return trial_key(self.config.label, self.controller, self.trial)


def trial_key(config_label: str, controller: str, trial: int) -> str:
    return f"{config_label}|{controller}|{int(trial)}"


def trial_rng(seed: int, trial: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(seeds.montecarlo_trial(seed, trial, stream))


def draw_trial_scenario(
    base: Scenario, family: TaskRanges, seed: int, trial: int, kinematics
) -> tuple[Scenario, dict]:
    """The scenario of trial `trial`: a random task around `base` (faults untouched).

    Redraws (deterministically, from the same stream) until the desired view and the start
    view see every mark. Returns (scenario, the drawn values for the trial row).
    """
    from models.puma560 import JOINT_LIMITS_RAD
    from simulation.build import resolve_task, start_configuration
    from vision.transforms import invert_pose

    rng = trial_rng(seed, trial, TASK_STREAM)
    lo = JOINT_LIMITS_RAD[:, 0] + LIMIT_MARGIN_RAD
    hi = JOINT_LIMITS_RAD[:, 1] - LIMIT_MARGIN_RAD
    last_error = ""
    for attempt in range(MAX_DRAWS):
        s = copy.deepcopy(base)
        k = s.task
        d = draw_task_values(k, family, rng)
        k.desired_q = np.clip(d.q_desired, lo, hi).tolist()  # clipped, not redrawn
        k.target_xyz_in_camera = d.target_xyz.tolist()
        k.target_rpy_deg_in_camera = d.target_rpy_deg.tolist()
        k.initial_joint_offset = d.displacement(family).tolist()
        k.initial_q = []
        s.seed = int(rng.integers(0, 2**31 - 1))
        q0 = start_configuration(s)
        if np.any(q0 < JOINT_LIMITS_RAD[:, 0]) or np.any(q0 > JOINT_LIMITS_RAD[:, 1]):
            last_error = "start posture outside the joint limits"
            continue
        try:
            validate(s, f"montecarlo trial {trial}")
            task = resolve_task(s, kinematics)
        except (ScenarioError, ValueError) as e:  # desired view does not see every mark
            last_error = str(e)
            continue
        from vision.marks import observe_marks

        _, _, vis = observe_marks(task.camera, kinematics.X_WC(task.q0), task.X_WT0, task.p_TM)
        if not np.all(vis):
            last_error = "start view does not see every mark"
            continue
        _draw_motion(s, seed, trial, kinematics)
        X_CdT = invert_pose(task.X_TCd)
        drawn = {
            "draws": attempt + 1,
            "task_seed": s.seed,
            "desired_q": np.round(k.desired_q, 5).tolist(),
            "initial_offset": np.round(k.initial_joint_offset, 5).tolist(),
            "offset_norm_rad": float(np.linalg.norm(k.initial_joint_offset)),
            "target_depth_m": float(X_CdT[2, 3]),
        }
        return s, drawn
    raise RuntimeError(f"trial {trial}: no valid task in {MAX_DRAWS} draws ({last_error})")


def _draw_motion(s: Scenario, seed: int, trial: int, kinematics) -> None:
    """Where the scenario moves its target: a linear motion keeps its speed in a random
    direction in the desired image plane; a circular one gets radius and period x U(0.75,
    1.25). A static scenario is left alone."""
    rng = trial_rng(seed, trial, MOTION_STREAM)
    t = s.target
    if t.motion == "linear":
        speed = float(np.linalg.norm(t.velocity_mps))
        a = rng.uniform(0.0, 2.0 * np.pi)
        R_WCd = kinematics.X_WC(np.asarray(s.task.desired_q, float))[:3, :3]
        t.velocity_mps = (speed * R_WCd @ np.array([np.cos(a), np.sin(a), 0.0])).tolist()
    elif t.motion == "circular":
        t.radius_m = float(t.radius_m * rng.uniform(0.75, 1.25))
        t.period_s = float(t.period_s * rng.uniform(0.75, 1.25))


def apply_fault_levels(s: Scenario, config: Config, seed: int, trial: int, kinematics) -> dict:
    """Apply the config's random-sign intrinsics error and random-direction target speed."""
    rng = trial_rng(seed, trial, FAULT_STREAM)
    signs = rng.choice([-1.0, 1.0], size=4)
    direction = rng.uniform(0.0, 2.0 * np.pi)
    out = {}
    if config.intrinsics_level is not None:
        s.faults.intrinsics_error = (config.intrinsics_level * signs).tolist()
    if config.speed_mps is not None and config.speed_mps > 0.0:
        R_WCd = kinematics.X_WC(np.asarray(s.task.desired_q, float))[:3, :3]
        v_W = config.speed_mps * R_WCd @ np.array([np.cos(direction), np.sin(direction), 0.0])
        s.target.motion = "linear"
        s.target.velocity_mps = v_W.tolist()
    out["intrinsics_error"] = list(s.faults.intrinsics_error)
    out["target_velocity_mps"] = list(s.target.velocity_mps) if s.target.motion == "linear" \
        else [0.0, 0.0, 0.0]
    return out


