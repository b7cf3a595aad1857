"""The neural servo against its teacher on held-out tasks (what `run.py compare` measures).

Held-out tasks come from a seed stream disjoint from training's (common.seeds.EVAL_STREAM),
drawn from fixed ranges (EVAL_RANGES: the case-study family's, the `TaskRanges()` defaults),
or from the checkpoint's own. Every task is run twice in the kinematic loop from the same
start: once by the teacher law, once by the network (`eval_job`); `summarize_tasks` gives the
chapter's Fig. 10/14 figures; `drake_case_study` runs the case study in the Drake loop
(simulation.simulate.simulate_task) with both laws.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import seeds
from experiments.training.patterns import (
    FrameRecorder,
    TaskRanges,
    kinematics,
    make_teacher,
    sample_task,
    task_rng,
)
from simulation.kinematic_loop import rollout
from simulation.scenario import Scenario

EVAL_RANGES = TaskRanges()  # fixed held-out ranges (the case-study family, default.yaml's)
ITERATIONS = 60  # the chapter's window for Figs. 10 and 14
CHAPTER_STEP_ERROR_RAD = 4e-6  # Fig. 10: "within the range of 4e-6 for specific joint angles"


@dataclass
class EvalJob:
    """Held-out task `index` of EVAL_STREAM (or the base scenario's own task), its start
    displacement scaled by displacement_scale, run for `steps` frames by both laws."""

    checkpoint: str
    base: Scenario
    teacher: str
    ranges: TaskRanges
    seed: int
    index: int
    steps: int
    displacement_scale: float = 1.0
    case_study: bool = False  # run the base scenario's own task instead of a random one


_LAWS: dict = {}


def _ann_law(path: str, task, kin):
    """The checkpoint's law for `task` (each worker process reads a checkpoint once)."""
    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.law import AnnLaw

    if path not in _LAWS:
        _LAWS[path] = load_checkpoint(path)
    model, meta = _LAWS[path]
    return AnnLaw(model, meta, task.camera, kin, task.period_s, task.num_points,
                  num_threads=1, source=f"checkpoint {path}")


def eval_job(job: EvalJob) -> dict:
    """Teacher and network from the same start; per-frame arrays of both."""
    from controllers.base import DIAG_INDEX
    from simulation.build import resolve_task

    kin = kinematics()
    if job.case_study:
        task = resolve_task(job.base, kin)
    else:
        rng = task_rng(job.seed, seeds.EVAL_STREAM, job.index)
        task, _ = sample_task(job.base, job.ranges, rng, kin, job.displacement_scale)
    teacher = make_teacher(job.base, job.teacher, task, kin)
    rt = rollout(task, teacher, kin, steps=job.steps)
    law = _ann_law(job.checkpoint, task, kin)
    rec = FrameRecorder(task.period_s, make_teacher(job.base, job.teacher, task, kin))
    rn = rollout(task, law, kin, steps=job.steps, on_frame=rec)
    lab = rec.arrays()
    n = min(len(lab["dq"]), len(rn.dq))
    return {
        "index": job.index, "scale": job.displacement_scale,
        "q_net": rn.q, "q_teacher": rt.q, "dq_net": rn.dq, "dq_teacher": rt.dq,
        "err_net": rn.feature_error_px(), "err_teacher": rt.feature_error_px(),
        "pose_net": rn.pose_error, "pose_teacher": rt.pose_error,
        "uv_net": rn.uv if job.case_study else None,
        "uv_teacher": rt.uv if job.case_study else None,
        "uv_desired": task.uv_desired, "camera": task.camera,
        "status_net": rn.status, "status_teacher": rt.status,
        "phase_teacher": rt.diagnostics[:, DIAG_INDEX["phase"]],
        "label_err": rn.dq[:n][lab["frame"][:n] < ITERATIONS] - lab["dq"][:n][lab["frame"][:n]
                                                                              < ITERATIONS],
        "ood_max": float(np.max(rn.diagnostics[:, DIAG_INDEX["ood_score"]])),
        "converge_px": task.converge_px,
    }


def converged(err: np.ndarray, status: str, px: float) -> bool:
    return status not in ("target_lost", "nonfinite") and len(err) > 0 and err[-1] < px


def summarize_tasks(results: list[dict]) -> dict:
    """Convergence and tracking metrics over a list of eval_job results."""
    conv_n = [converged(r["err_net"], r["status_net"], r["converge_px"]) for r in results]
    conv_t = [converged(r["err_teacher"], r["status_teacher"], r["converge_px"]) for r in results]
    step_err, traj = [], []
    for r in results:
        n = min(ITERATIONS, len(r["dq_net"]), len(r["dq_teacher"]))
        step_err.append(r["dq_net"][:n] - r["dq_teacher"][:n])
        traj.append(float(np.max(np.abs(r["q_net"][:n] - r["q_teacher"][:n]))))
    E = np.concatenate(step_err)
    L = np.concatenate([r["label_err"] for r in results])
    A = np.abs(E)
    return {
        "tasks": len(results),
        "convergence_rate": float(np.mean(conv_n)),
        "teacher_convergence_rate": float(np.mean(conv_t)),
        "dq_step_error_rms_rad": float(np.sqrt(np.mean(E**2))),
        "dq_step_error_max_rad": float(np.max(A)),
        "dq_step_error_median_abs_rad": float(np.median(A)),
        # The chapter's Fig. 10 claim is per joint: "within 4e-6 for specific joint angles".
        "dq_step_error_by_joint": {
            "rms_rad": np.sqrt(np.mean(E**2, axis=0)).tolist(),
            "median_abs_rad": np.median(A, axis=0).tolist(),
            "within_chapter_fraction": np.mean(A <= CHAPTER_STEP_ERROR_RAD, axis=0).tolist(),
        },
        "dq_step_error_within_chapter_fraction": float(np.mean(A <= CHAPTER_STEP_ERROR_RAD)),
        "dq_label_error_rms_rad": float(np.sqrt(np.mean(L**2))) if len(L) else None,
        "dq_label_error_max_rad": float(np.max(np.abs(L))) if len(L) else None,
        "joint_traj_diff_median_rad": float(np.median(traj)),
        "joint_traj_diff_max_rad": float(np.max(traj)),
        "final_error_px_median": float(np.median([r["err_net"][-1] for r in results])),
        "ood_max": float(np.max([r["ood_max"] for r in results])),
    }


def training_streams(provenance: dict) -> set[int]:
    """The seed streams a checkpoint's training drew its tasks from (its provenance)."""
    return {int(s) for s in provenance.get("train_tasks", {}).get(
        "streams", [seeds.TRAIN_TEACHER_STREAM, seeds.TRAIN_NOISY_STREAM])}


def drake_case_study(checkpoint: str, base: Scenario, teacher: str) -> dict:
    """The case study in the Drake loop (dynamics, torque control) with the net and teacher."""
    from controllers.ann.law import AnnLaw
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task
    from simulation.simulate import simulate_task

    kin = PumaKinematics()
    task = resolve_task(base, kin)
    out = {}
    laws = {"ann": AnnLaw.from_checkpoint(checkpoint, task.camera, kin, task.period_s,
                                          task.num_points),
            teacher: make_teacher(base, teacher, task, kin)}
    for name, law in laws.items():
        r = simulate_task(task, law, kinematics=kin)
        m = r.metrics
        out[name] = {k: m[k] for k in ("status", "converged", "final_feature_error_px",
                                       "time_to_converge_s", "iterations", "faults",
                                       "wall_time_s", "real_time_factor")}
    return out
