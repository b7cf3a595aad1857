"""The neural servo against its teacher on held-out tasks (what `run.py compare` measures).

Held-out tasks come from seed streams disjoint from training's and from each other
(common.seeds.eval_stream(j) = 1000 + j), drawn from a fixed family: `training` (EVAL_RANGES:
the case-study family's, the `TaskRanges()` defaults, or the checkpoint's own ranges) or
`rotation` (the same, with the start turned 60-120 deg about the optical axis, ROTATION_DEG).
Every task is run twice in the kinematic loop from the same start: once by the teacher law,
once by the network (`eval_job`); `summarize_tasks` gives the chapter's Fig. 10/14 figures
for a list of tasks, `summarize_streams` per stream, pooled (with 95 % intervals) and the
worst stream; `drake_case_study` runs the case study in the Drake loop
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
ROTATION_DEG = (60.0, 120.0)  # the rotation family: |start turn about the optical axis| (deg)
FAMILIES = ("training", "rotation")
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
    stream: int = seeds.EVAL_STREAM  # the held-out stream (common.seeds.eval_stream)
    family: str = "training"  # training | rotation (FAMILIES)
    law: str = "network"  # network | mean_gain (the baseline; _ann_law)
    newton_steps: int = 0  # AnnLaw's forward-Jacobian refinement of the joint map


_LAWS: dict = {}


def _ann_law(path: str, task, kin, law: str = "network", newton_steps: int = 0,
             teacher_law=None):
    """The checkpoint's law for `task` (each worker process reads a checkpoint once); law
    "mean_gain": the same law with every network replaced by its mean training label
    (controllers.ann.network.mean_gain_model, the constant baseline); teacher_law: the
    task's analytic teacher (needed by PBVS-, 2 1/2-D- and partitioned-taught networks,
    which run its twist)."""
    from controllers.ann.checkpoint import load_checkpoint
    from controllers.ann.law import law_from_model
    from controllers.ann.network import mean_gain_model

    if path not in _LAWS:
        _LAWS[path] = load_checkpoint(path)
    model, meta = _LAWS[path]
    if law == "mean_gain":
        model = mean_gain_model(model)
    elif law != "network":
        raise ValueError(f"law {law!r}: expected network or mean_gain")
    return law_from_model(model, meta, task.camera, kin, task.period_s, task.num_points,
                          num_threads=1, source=f"checkpoint {path}",
                          newton_steps=newton_steps, teacher_law=teacher_law)


def eval_job(job: EvalJob) -> dict:
    """Teacher and network from the same start; per-frame arrays of both."""
    from controllers.base import DIAG_INDEX, Fault
    from simulation.build import resolve_task

    kin = kinematics()
    if job.case_study:
        task = resolve_task(job.base, kin)
    else:
        rng = task_rng(job.seed, job.stream, job.index)
        turn = ROTATION_DEG if job.family == "rotation" else None
        task, _ = sample_task(job.base, job.ranges, rng, kin, job.displacement_scale,
                              optical_turn_deg=turn)
    teacher = make_teacher(job.base, job.teacher, task, kin)
    rt = rollout(task, teacher, kin, steps=job.steps)
    law = _ann_law(job.checkpoint, task, kin, job.law, job.newton_steps,
                   make_teacher(job.base, job.teacher, task, kin))
    rec = FrameRecorder(task.period_s, make_teacher(job.base, job.teacher, task, kin))
    rn = rollout(task, law, kin, steps=job.steps, on_frame=rec)
    lab = rec.arrays()
    n = min(len(lab["dq"]), len(rn.dq))
    return {
        "index": job.index, "scale": job.displacement_scale, "stream": job.stream,
        "q_net": rn.q, "q_teacher": rt.q, "dq_net": rn.dq, "dq_teacher": rt.dq,
        "err_net": rn.feature_error_px(), "err_teacher": rt.feature_error_px(),
        "pose_net": rn.pose_error, "pose_teacher": rt.pose_error,
        "uv_net": rn.uv if job.case_study else None,
        "uv_teacher": rt.uv if job.case_study else None,
        "uv_desired": task.uv_desired, "camera": task.camera,
        "status_net": rn.status, "status_teacher": rt.status,
        "phase_teacher": rt.diagnostics[:, DIAG_INDEX["phase"]],
        "phase_net": rn.diagnostics[:, DIAG_INDEX["phase"]],
        "label_err": rn.dq[:n][lab["frame"][:n] < ITERATIONS] - lab["dq"][:n][lab["frame"][:n]
                                                                              < ITERATIONS],
        "ood_max": float(np.max(rn.diagnostics[:, DIAG_INDEX["ood_score"]])),
        "ood_frames": int(np.count_nonzero(
            rn.diagnostics[:, DIAG_INDEX["faults"]].astype(int) & int(Fault.OUT_OF_DISTRIBUTION))),
        "converge_px": task.converge_px,
    }


def converged(err: np.ndarray, status: str, px: float) -> bool:
    return (status not in ("target_lost", "nonfinite", "out_of_distribution")
            and len(err) > 0 and err[-1] < px)


def switch_frame(phase: np.ndarray | None) -> int:
    """The first frame in RIVES phase 2 or later (the latched 1 -> 2 switch), -1 if none
    (IBVS laws report phase 0)."""
    if phase is None:
        return -1
    k = np.nonzero(np.asarray(phase) >= 1.5)[0]
    return int(k[0]) if len(k) else -1


def switch_mismatch(r: dict, n_iter: int = ITERATIONS) -> bool:
    """Whether the network's loop left RIVES phase 1 on another frame than its teacher's,
    within the first n_iter frames (the per-step figure's window). False for a network that
    runs no RIVES phases (phase 0 throughout: IBVS-taught, the chapter's network)."""
    if not np.any(np.asarray(r.get("phase_net", [0.0])) > 0.5):
        return False
    a, b = switch_frame(r.get("phase_net")), switch_frame(r.get("phase_teacher"))
    a, b = (x if 0 <= x < n_iter else -1 for x in (a, b))
    return a != b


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
        "switch_mismatches": int(sum(switch_mismatch(r) for r in results)),
        "ood_tasks": int(sum(bool(r.get("ood_frames", 0)) for r in results)),
        "failed_tasks": [int(r["index"]) for r, c in zip(results, conv_n, strict=True)
                         if not c],
    }


def _step_rms(results: list[dict]) -> float:
    E = np.concatenate([r["dq_net"][:n] - r["dq_teacher"][:n] for r in results
                        for n in [min(ITERATIONS, len(r["dq_net"]), len(r["dq_teacher"]))]])
    return float(np.sqrt(np.mean(E**2)))


def _traj_median(results: list[dict]) -> float:
    return float(np.median([np.max(np.abs(r["q_net"][:n] - r["q_teacher"][:n]))
                            for r in results
                            for n in [min(ITERATIONS, len(r["q_net"]), len(r["q_teacher"]))]]))


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k / n (Wilson 1927)."""
    if n <= 0:
        raise ValueError("wilson_interval: n must be > 0")
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def bootstrap_interval(results: list[dict], stat, seed: int, resamples: int = 1000,
                       ) -> tuple[float, float]:
    """95 % percentile bootstrap interval of stat(tasks), resampling whole tasks (a task's
    frames are not independent); seeded (common.seeds.bootstrap)."""
    rng = np.random.default_rng(seeds.bootstrap(seed))
    n = len(results)
    vals = [stat([results[i] for i in rng.integers(0, n, n)]) for _ in range(resamples)]
    lo, hi = np.percentile(vals, [2.5, 97.5])
    return float(lo), float(hi)


STREAM_KEYS = ("tasks", "convergence_rate", "teacher_convergence_rate",
               "dq_step_error_rms_rad", "dq_step_error_max_rad", "joint_traj_diff_median_rad",
               "switch_mismatches", "ood_tasks", "failed_tasks", "final_error_px_median",
               "dq_step_error_by_joint")
WORST = {"convergence_rate": min, "dq_step_error_rms_rad": max,
         "joint_traj_diff_median_rad": max, "switch_mismatches": max}


def summarize_streams(results: list[dict], seed: int, resamples: int = 1000) -> dict:
    """Per held-out stream (STREAM_KEYS of summarize_tasks), pooled over all (every key of
    summarize_tasks, plus ci95: Wilson for the convergence rate, task bootstrap for the
    step RMS and the trajectory median) and the worst stream's value of each WORST key and,
    per joint, of the median step difference."""
    by: dict[int, list[dict]] = {}
    for r in results:
        by.setdefault(int(r["stream"]), []).append(r)
    streams = []
    for st in sorted(by):
        m = summarize_tasks(by[st])
        streams.append({"stream": st, **{k: m[k] for k in STREAM_KEYS}})
    pooled = summarize_tasks(results)
    k = int(round(pooled["convergence_rate"] * len(results)))
    pooled["ci95"] = {
        "convergence_rate": list(wilson_interval(k, len(results))),
        "dq_step_error_rms_rad": list(bootstrap_interval(results, _step_rms, seed, resamples)),
        "joint_traj_diff_median_rad": list(bootstrap_interval(results, _traj_median, seed,
                                                              resamples)),
    }
    worst = {key: fn(s[key] for s in streams) for key, fn in WORST.items()}
    # per joint, the largest of the streams' median |dq_net - dq_teacher| (the chapter's 4e-6)
    worst["dq_step_error_median_abs_by_joint_rad"] = np.max(
        [s["dq_step_error_by_joint"]["median_abs_rad"] for s in streams], axis=0).tolist()
    return {"streams": streams, "pooled": pooled, "worst_stream": worst}


def held_out_streams(count: int, provenance: dict) -> list[int]:
    """The first `count` held-out streams (common.seeds.eval_stream); ValueError if one is a
    stream the checkpoint's training drew from (its provenance)."""
    out = [seeds.eval_stream(j) for j in range(count)]
    clash = sorted(set(out) & training_streams(provenance))
    if clash:
        raise ValueError(f"was trained on stream {', '.join(map(str, clash))}, the held-out "
                         f"stream(s) {out}")
    return out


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
                                          task.num_points,
                                          teacher_law=make_teacher(base, teacher, task, kin)),
            teacher: make_teacher(base, teacher, task, kin)}
    for name, law in laws.items():
        r = simulate_task(task, law, kinematics=kin)
        m = r.metrics
        out[name] = {k: m[k] for k in ("status", "converged", "final_feature_error_px",
                                       "time_to_converge_s", "iterations", "faults",
                                       "wall_time_s", "real_time_factor")}
    return out
