"""Running and judging one trial (in whichever process the executor puts it).

A trial has converged when it ended without a fault (status converged, or not_converged at
the time limit) and its TRUE final error -- the RMS pixel error of the marks projected without
noise from the arm's final posture -- is below the scenario's converge_px. Only scalars leave
a trial: its per-frame logs are dropped as soon as it is judged.
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from common.signals import STOP_STATUSES, raise_stop
from experiments.montecarlo.trials import Job, apply_fault_levels, draw_trial_scenario
from simulation.scenario import validate

# Statuses after which a trial may still count as converged (judged on the true error).
# Ran to the end (or stopped once converged): judged by the noise-free final error.
SETTLED_STATUSES = ("converged", "not_converged", "tracking")
_KIN = None  # this process's PumaKinematics (one per worker process, built on first use)


def _kinematics():
    global _KIN
    if _KIN is None:
        from models.kinematics import PumaKinematics

        _KIN = PumaKinematics()
    return _KIN


def _has_nan(arrays) -> bool:
    return any(np.isnan(np.asarray(a)).any() for a in arrays)


def run_trial(job: Job) -> dict:
    """Run one trial; never raises (an exception becomes status 'exception' in the row)."""
    kin = _kinematics()
    row = {"config": job.config.label, "sweep_key": job.config.sweep_key,
           "sweep_value": job.config.sweep_value, "controller": job.controller,
           "trial": job.trial}
    t0 = time.perf_counter()
    try:
        from simulation.build import make_law, resolve_task

        s, drawn = draw_trial_scenario(job.config.scenario, job.family, job.seed, job.trial, kin)
        row.update(drawn)
        row.update(apply_fault_levels(s, job.config, job.seed, job.trial, kin))
        s.controller.name = job.controller
        validate(s, f"montecarlo trial {job.trial}")
        task = resolve_task(s, kin)
        law = make_law(s, task, kin)
        if job.kinematic:
            row.update(_run_kinematic(task, law, kin, job.stop_after_converged_s is not None))
        else:
            row.update(_run_drake(task, law, kin, job.stop_after_converged_s))
    except Exception as e:  # noqa: BLE001 - counted as an uncaught exception, never lost
        row.update(status="exception", message=f"{type(e).__name__}: {e}",
                   traceback=traceback.format_exc(limit=6), converged=False)
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def true_feature_error_px(task, kin, q: np.ndarray, t: float) -> float:
    """RMS pixel error (px) of the marks seen without noise from posture q (6,) rad at time
    t (s): the servo's real accuracy, which pixel noise hides from the measured error."""
    from simulation.metrics import feature_error_px
    from vision.marks import observe_marks

    uv, _, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT(t), task.p_TM)
    return float(feature_error_px(uv.reshape(1, -1), task.uv_desired, vis[None])[0])


def true_time_to_converge(task, kin, q: np.ndarray, t: np.ndarray) -> float | None:
    """First time (s) from which the TRUE error (true_feature_error_px of the postures q
    (K, 6) rad at the times t (K,) s, the last one the run's end) stays below converge_px to
    the end; None if the last one is not below. Unlike time_to_converge_s (of the measured
    error, which pixel noise keeps near its floor and pushes over the line now and then),
    this is the servo's own settling time to converge_px."""
    from simulation.metrics import time_to_converge

    err = np.array([true_feature_error_px(task, kin, qk, float(tk))
                    for qk, tk in zip(q, t, strict=True)])
    return time_to_converge(np.asarray(t, float), err, task.converge_px) if len(err) else None


def _judge(task, kin, status: str, q_end: np.ndarray, t_end: float) -> dict:
    true_err = true_feature_error_px(task, kin, q_end, t_end)
    return {"final_true_error_px": true_err,
            "converged": bool(status in SETTLED_STATUSES and true_err < task.converge_px)}


def frame_postures(logs: dict[str, np.ndarray], q0: np.ndarray, t_end: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The arm's postures (K + 1, 6) rad at the K logged frame times and at the run's end
    t_end, and those times (K + 1,) s, from a Drake run's state log (the sample at each
    frame time; q0 when nothing was logged)."""
    t_state, state = logs["state_t"], logs["state"]
    if len(t_state) == 0:
        return np.asarray(q0, float)[None], np.array([float(t_end)])
    t = np.append(logs["uv_t"], float(t_end))
    rows = np.minimum(np.searchsorted(t_state, t - 1e-9), len(t_state) - 1)
    return state[rows, :6], t


def _run_drake(task, law, kin, stop_after: float) -> dict:
    from simulation.simulate import simulate_task

    r = simulate_task(task, law, stop_after_converged_s=stop_after, kinematics=kin)
    if r.status in STOP_STATUSES:  # Ctrl-C / SIGTERM in this process: the run stops, the
        raise_stop(r.status)  # trial is not a result (--resume redoes it)
    m = r.metrics
    logs = r.logs
    nan = _has_nan(logs[k] for k in ("state", "command", "diagnostics", "uv", "torque"))
    q_end = logs["state"][-1, :6] if len(logs["state"]) else task.q0
    q_frames, t_frames = frame_postures(logs, task.q0, m["end_time_s"])
    return {
        "status": m["status"], "message": m["message"],
        **_judge(task, kin, m["status"], q_end, m["end_time_s"]),
        "initial_error_px": m["initial_feature_error_px"],
        "final_error_px": m["final_feature_error_px"],
        "iterations": m["iterations"], "time_to_converge_s": m["time_to_converge_s"],
        "true_time_to_converge_s": true_time_to_converge(task, kin, q_frames, t_frames),
        "end_time_s": m["end_time_s"], "sim_wall_time_s": m["wall_time_s"],
        "torque_saturation_fraction": m["torque_saturation_fraction"],
        "max_jacobian_condition": m["max_jacobian_condition"],
        "max_damping": m["max_damping"], "joint_limit_violated": m["joint_limit_violated"],
        "faults": {k: v["first_time_s"] for k, v in m["faults"].items()},
        "nan": bool(nan or m["status"] == "nonfinite"),
        # The depths the controller received (sensing.depth) against the truth, this trial.
        "depth_rel_err_p50": (m.get("depth_relative_error") or {}).get("median"),
        "depth_rel_err_p95": (m.get("depth_relative_error") or {}).get("p95"),
    }


def _run_kinematic(task, law, kin, stop: bool = True) -> dict:
    """A --kinematic trial: stopped at its first frame below converge_px (stop), else run to
    the task's duration."""
    from controllers.base import DIAG_INDEX
    from simulation.metrics import first_fault_times, time_to_converge

    r = _rollout(task, law, kin) if stop else _rollout(task, law, kin, stop_when_converged=False)
    err = r.feature_error_px() if len(r.t) else np.array([np.inf])
    t = r.t if len(r.t) else np.array([0.0])
    t_conv = time_to_converge(t, err, task.converge_px)
    diag = r.diagnostics
    return {
        "status": r.status, "message": r.message,
        **_judge(task, kin, r.status, r.q[-1] if len(r.q) else task.q0, float(t[-1])),
        "initial_error_px": float(err[0]), "final_error_px": float(err[-1]),
        "iterations": None if t_conv is None else int(round(t_conv / task.period_s)),
        "time_to_converge_s": t_conv, "end_time_s": float(t[-1]),
        "true_time_to_converge_s": true_time_to_converge(task, kin, r.q, r.t)
        if len(r.t) else None,
        "torque_saturation_fraction": 0.0,
        "max_jacobian_condition": float(np.max(diag[:, DIAG_INDEX["jacobian_condition"]]))
        if len(diag) else 0.0,
        "max_damping": float(np.max(diag[:, DIAG_INDEX["damping"]])) if len(diag) else 0.0,
        "joint_limit_violated": False,
        "faults": {k: v["first_time_s"] for k, v in first_fault_times(r.t, diag).items()}
        if len(diag) else {},
        "nan": bool(_has_nan([r.q, r.qdot, r.diagnostics, r.uv]) or r.status == "nonfinite"),
    }


def _rollout(task, law, kin, stop_when_converged: bool = True):
    from simulation.kinematic_loop import rollout

    return rollout(task, law, kin, stop_when_converged=stop_when_converged)


