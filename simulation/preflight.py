"""Refuse a task that cannot run before it runs, so it is never reported as converged.

A camera that sees no mark at the start, or whose desired view puts every mark within a few
pixels (a degenerate camera, e.g. --set camera.fx=1e-9), would "converge" in 0 iterations:
the feature error is small because nothing is measured. `check_task_runs` raises
`TaskError` (a ScenarioError: exit code 2 from run.py) naming what is wrong and the keys
that decide it.
"""

from __future__ import annotations

import numpy as np

from models.kinematics import PumaKinematics
from simulation.scenario import ScenarioError
from simulation.task import ServoTask
from vision.marks import observe_marks

MIN_MARKS = 4  # the fewest marks in view of the desired camera a servo can use
SPREAD_FACTOR = 10.0  # the desired marks must span this many times converge_px


class TaskError(ScenarioError):
    """A task that cannot be servoed (nothing in view, a degenerate camera)."""


def desired_spread_px(task: ServoTask) -> float:
    """The largest distance (px) between two visible marks of the desired view."""
    uv = task.uv_desired
    d = uv[:, None, :] - uv[None, :, :]
    return float(np.sqrt((d * d).sum(-1)).max()) if len(uv) else 0.0


def check_task_runs(task: ServoTask, kinematics: PumaKinematics, source: str) -> None:
    """TaskError unless the start view shows a mark and the desired view >= MIN_MARKS marks
    spread over more than SPREAD_FACTOR * converge_px."""
    cam = task.camera
    keys = "camera.fx/fy/cx/cy, task.target_xyz_in_camera"
    _, _, vis_d = observe_marks(cam, task.X_WCd(0.0), task.X_WT(0.0), task.p_TM)
    if int(vis_d.sum()) < MIN_MARKS:
        raise TaskError(f"{source}: the desired view shows {int(vis_d.sum())} of "
                        f"{len(vis_d)} marks (at least {MIN_MARKS} are needed; see {keys})")
    spread = desired_spread_px(task)
    if not spread > SPREAD_FACTOR * task.converge_px:
        raise TaskError(
            f"{source}: the desired marks span only {spread:.3g} px, not more than "
            f"{SPREAD_FACTOR:g} x converge_px = {SPREAD_FACTOR * task.converge_px:g} px: the "
            f"camera (fx {cam.fx:g}, fy {cam.fy:g} px) cannot tell the poses apart, a run "
            "would 'converge' without moving (camera.fx/fy, converge_px)")
    _, _, vis0 = observe_marks(cam, kinematics.X_WC(task.q0), task.X_WT(0.0), task.p_TM)
    if not vis0.any():
        raise TaskError(f"{source}: no mark is in view at the start (the start posture, "
                        "task.initial_joint_offset / task.initial_q, points the camera away "
                        "from the target)")
