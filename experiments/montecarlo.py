"""Monte Carlo evaluation: N seeded random servo tasks per controller, with fault sweeps.

    python run.py montecarlo [--controller ibvs|rives|ann|all] [--trials N] [--seed S]
        [--workers K] [--scenario NAME] [--set KEY=VALUE ...] [--sweep KEY=v1,v2,...]
        [--duration S] [--kinematic] [--out DIR]

Trial i draws its task from `np.random.default_rng([seed, 7, i])` around the scenario's
task (`TrialFamily`): the desired posture, the target's pose in front of the desired camera
and the start offset; where the scenario moves its target, the motion too (`_draw_motion`).
The same trial index gives the same task for every controller and every sweep point (common
random numbers), and the results do not depend on the worker count.

Fault levels are scenario keys (faults.pixel_noise_px, faults.latency_frames, faults.dropout,
faults.depth_error, faults.torque_limit_scale, ...). Two keys have Monte Carlo meanings when
given a scalar: `faults.intrinsics_error=f` gives each of (fx, fy, cx, cy) an error of +-f
with a per-trial random sign, and `target.speed_mps=s` moves the target linearly at s m/s in a
per-trial random direction in the desired camera's image plane. Each `--sweep` key is varied
alone, the others staying at the baseline (scenario + --set).

A trial has converged when it ended without a fault (status converged, or not_converged
at the time limit) and its TRUE final error -- the RMS pixel error of the marks projected
without noise from the arm's final posture -- is below the scenario's converge_px. Pixel
noise hides the true error from the measured one (with 1 px noise the measured RMS error
never falls below ~1.4 px), so the measured final error is reported separately.

Outputs (atomic) in --out: trials.csv (one row per trial), summary.json, summary.txt and
figures (success rate against each swept key; the distribution of final errors).
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import multiprocessing as mp
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from simulation.scenario import CONTROLLERS, DEFAULT_SCENARIO, Scenario, ScenarioError, validate

# Keys a scalar sweep / --set value gives a Monte Carlo meaning to (see the module docstring).
INTRINSICS_KEY = "faults.intrinsics_error"
SPEED_KEY = "target.speed_mps"
TASK_STREAM = 7  # rng stream tags: [seed, TASK_STREAM, i] for the task, [.., FAULT_STREAM]
FAULT_STREAM = 8
MOTION_STREAM = 9
MAX_DRAWS = 200  # attempts to draw a trial whose desired and start views see every mark

# Statuses counted as uncaught exceptions: an exception inside a Drake system (simulate_task's
# 'error') or anywhere else in the trial ('exception').
EXCEPTION_STATUSES = ("error", "exception")


@dataclass(frozen=True)
class TrialFamily:
    """Half-widths of the uniform draws around the scenario's task (per joint / axis)."""

    desired_q_rad: tuple[float, ...] = (0.30, 0.15, 0.15, 0.30, 0.25, 0.50)
    target_xyz_m: tuple[float, ...] = (0.04, 0.03, 0.08)
    target_rpy_deg: tuple[float, ...] = (12.0, 12.0, 25.0)
    # Start offset from the desired posture; the case study's is (-.04, .05, -.04, .1, .08, .3).
    initial_offset_rad: tuple[float, ...] = (0.06, 0.06, 0.06, 0.15, 0.12, 0.35)
    limit_margin_rad: float = 0.1  # keep the desired posture this far inside the joint limits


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
    family: TrialFamily
    seed: int
    stop_after_converged_s: float
    kinematic: bool


# ----------------------------------------------------------------------------- trial draws
def trial_rng(seed: int, trial: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, int(trial)])


def draw_trial_scenario(
    base: Scenario, family: TrialFamily, seed: int, trial: int, kinematics
) -> tuple[Scenario, dict]:
    """The scenario of trial `trial`: a random task around `base` (faults untouched).

    Redraws (deterministically, from the same stream) until the desired view and the start
    view see every mark. Returns (scenario, the drawn values for the trial row).
    """
    from models.puma560 import JOINT_LIMITS_RAD
    from simulation.build import resolve_task, start_configuration
    from vision.transforms import invert_pose

    rng = trial_rng(seed, trial, TASK_STREAM)
    lo = JOINT_LIMITS_RAD[:, 0] + family.limit_margin_rad
    hi = JOINT_LIMITS_RAD[:, 1] - family.limit_margin_rad
    last_error = ""
    for attempt in range(MAX_DRAWS):
        s = copy.deepcopy(base)
        k = s.task
        qd = np.asarray(k.desired_q, float) + rng.uniform(-1, 1, 6) * family.desired_q_rad
        k.desired_q = np.clip(qd, lo, hi).tolist()
        k.target_xyz_in_camera = (np.asarray(k.target_xyz_in_camera, float)
                                  + rng.uniform(-1, 1, 3) * family.target_xyz_m).tolist()
        k.target_rpy_deg_in_camera = (np.asarray(k.target_rpy_deg_in_camera, float)
                                      + rng.uniform(-1, 1, 3) * family.target_rpy_deg).tolist()
        k.initial_joint_offset = (rng.uniform(-1, 1, 6) * family.initial_offset_rad).tolist()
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


# ----------------------------------------------------------------------------- one trial
_KIN = None


def _worker_init() -> None:
    """Each worker process builds its own PumaKinematics (not thread/process shareable)."""
    global _KIN
    import threading

    from models.kinematics import PumaKinematics

    # tqdm's default lock is a multiprocessing semaphore, which a terminated worker would leak.
    tqdm.set_lock(threading.RLock())
    _KIN = PumaKinematics()


def _kinematics():
    if _KIN is None:
        _worker_init()
    return _KIN


def _has_nan(arrays) -> bool:
    return any(np.isnan(np.asarray(a, float)).any() for a in arrays)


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
            row.update(_run_kinematic(task, law, kin))
        else:
            row.update(_run_drake(task, law, kin, job.stop_after_converged_s))
    except Exception as e:  # noqa: BLE001 - counted as an uncaught exception, never lost
        row.update(status="exception", message=f"{type(e).__name__}: {e}",
                   traceback=traceback.format_exc(limit=6), converged=False)
    row["wall_time_s"] = time.perf_counter() - t0
    return row


# Statuses after which a trial may still count as converged (judged on the true error).
SETTLED_STATUSES = ("converged", "not_converged")


def true_feature_error_px(task, kin, q: np.ndarray, t: float) -> float:
    """RMS pixel error (px) of the marks seen without noise from posture q (6,) rad at time
    t (s): the servo's real accuracy, which pixel noise hides from the measured error."""
    from simulation.metrics import feature_error_px
    from vision.marks import observe_marks

    uv, _, vis = observe_marks(task.camera, kin.X_WC(q), task.X_WT(t), task.p_TM)
    return float(feature_error_px(uv.reshape(1, -1), task.uv_desired, vis[None])[0])


def _judge(task, kin, status: str, q_end: np.ndarray, t_end: float) -> dict:
    true_err = true_feature_error_px(task, kin, q_end, t_end)
    return {"final_true_error_px": true_err,
            "converged": bool(status in SETTLED_STATUSES and true_err < task.converge_px)}


def _run_drake(task, law, kin, stop_after: float) -> dict:
    from simulation.simulate import simulate_task

    r = simulate_task(task, law, stop_after_converged_s=stop_after, kinematics=kin)
    m = r.metrics
    logs = r.logs
    nan = _has_nan(logs[k] for k in ("state", "command", "diagnostics", "uv", "torque"))
    q_end = logs["state"][-1, :6] if len(logs["state"]) else task.q0
    return {
        "status": m["status"], "message": m["message"],
        **_judge(task, kin, m["status"], q_end, m["end_time_s"]),
        "initial_error_px": m["initial_feature_error_px"],
        "final_error_px": m["final_feature_error_px"],
        "iterations": m["iterations"], "time_to_converge_s": m["time_to_converge_s"],
        "end_time_s": m["end_time_s"], "sim_wall_time_s": m["wall_time_s"],
        "torque_saturation_fraction": m["torque_saturation_fraction"],
        "max_jacobian_condition": m["max_jacobian_condition"],
        "max_damping": m["max_damping"], "joint_limit_violated": m["joint_limit_violated"],
        "faults": {k: v["first_time_s"] for k, v in m["faults"].items()},
        "nan": bool(nan or m["status"] == "nonfinite"),
    }


def _run_kinematic(task, law, kin) -> dict:
    from controllers.base import DIAG_INDEX
    from simulation.metrics import first_fault_times, time_to_converge

    r = _rollout(task, law, kin)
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
        "torque_saturation_fraction": 0.0,
        "max_jacobian_condition": float(np.max(diag[:, DIAG_INDEX["jacobian_condition"]]))
        if len(diag) else 0.0,
        "max_damping": float(np.max(diag[:, DIAG_INDEX["damping"]])) if len(diag) else 0.0,
        "joint_limit_violated": False,
        "faults": {k: v["first_time_s"] for k, v in first_fault_times(r.t, diag).items()}
        if len(diag) else {},
        "nan": bool(_has_nan([r.q, r.qdot, r.diagnostics, r.uv]) or r.status == "nonfinite"),
    }


def _rollout(task, law, kin):
    from simulation.kinematic_loop import rollout

    return rollout(task, law, kin, stop_when_converged=True)


# ----------------------------------------------------------------------------- statistics
def _quantile(x: np.ndarray, q: float) -> float | None:
    x = np.asarray([v for v in x if v is not None and not np.isnan(v)], float)
    if len(x) == 0:
        return None
    return float(np.quantile(x, q, method="inverted_cdf"))


def summarize_rows(rows: list[dict]) -> dict:
    """The statistics of one controller's trials (see the module docstring)."""
    n = len(rows)
    status = [r["status"] for r in rows]
    failures: dict[str, int] = {}
    for r in rows:
        if not r.get("converged", False):
            cause = "true_error_above_threshold" if r["status"] == "converged" else r["status"]
            failures[cause] = failures.get(cause, 0) + 1
    flags: dict[str, int] = {}
    for r in rows:
        for f in r.get("faults", {}) or {}:
            flags[f] = flags.get(f, 0) + 1
    conv = [r for r in rows if r.get("converged", False)]
    its = [r["iterations"] for r in conv if r.get("iterations") is not None]
    times = [r["time_to_converge_s"] for r in conv if r.get("time_to_converge_s") is not None]
    final = np.array([r.get("final_true_error_px", np.inf) for r in rows], float)
    measured = np.array([r.get("final_error_px", np.inf) for r in rows], float)
    sat = [r.get("torque_saturation_fraction", 0.0) for r in rows if "status" in r]
    return {
        "trials": n,
        "converged": len(conv),
        "convergence_rate": len(conv) / n if n else None,
        "final_error_px_p50": _quantile(final, 0.5),
        "final_error_px_p95": _quantile(final, 0.95),
        "measured_final_error_px_p50": _quantile(measured, 0.5),
        "iterations_to_converge_median": float(np.median(its)) if its else None,
        "time_to_converge_s_median": float(np.median(times)) if times else None,
        "nan_count": int(sum(bool(r.get("nan", False)) for r in rows)),
        "uncaught_exceptions": int(sum(st in EXCEPTION_STATUSES for st in status)),
        "failures": dict(sorted(failures.items())),
        "fault_flags": dict(sorted(flags.items())),
        "torque_saturation_fraction_mean": float(np.mean(sat)) if sat else 0.0,
        "wall_time_s_mean": float(np.mean([r["wall_time_s"] for r in rows])) if n else 0.0,
    }


def build_summary(rows: list[dict], configs: list[Config], controllers: list[str],
                  meta: dict, unbuildable: dict[str, str]) -> dict:
    """summary.json: per controller over all trials, and per config x controller."""
    by_ctl = {c: [r for r in rows if r["controller"] == c] for c in controllers}
    out_configs = []
    for cfg in configs:
        out_configs.append({
            "label": cfg.label, "sweep_key": cfg.sweep_key, "sweep_value": cfg.sweep_value,
            "overrides": cfg.overrides,
            "controllers": {c: summarize_rows([r for r in by_ctl[c] if r["config"] == cfg.label])
                            for c in controllers},
        })
    ctl_summary = {c: summarize_rows(by_ctl[c]) for c in controllers}
    for name, err in unbuildable.items():
        ctl_summary[name] = {"error": err}
    return {"meta": meta, "controllers": ctl_summary, "configs": out_configs}


# ----------------------------------------------------------------------------- outputs
CSV_FIELDS = (
    "config", "sweep_key", "sweep_value", "controller", "trial", "status", "converged",
    "initial_error_px", "final_error_px", "final_true_error_px", "iterations",
    "time_to_converge_s", "end_time_s",
    "wall_time_s", "torque_saturation_fraction", "max_jacobian_condition", "max_damping",
    "joint_limit_violated", "nan", "faults", "task_seed", "draws", "offset_norm_rad",
    "target_depth_m", "desired_q", "initial_offset", "intrinsics_error", "target_velocity_mps",
    "message",
)


def rows_to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        rr = dict(r)
        for k in ("faults", "desired_q", "initial_offset", "intrinsics_error",
                  "target_velocity_mps", "sweep_value"):
            if isinstance(rr.get(k), dict):
                rr[k] = ";".join(f"{a}@{b:.3f}" for a, b in rr[k].items())
            elif isinstance(rr.get(k), list | tuple):
                rr[k] = " ".join(f"{v:.5g}" if isinstance(v, float) else str(v) for v in rr[k])
        w.writerow(rr)
    return buf.getvalue()


def write_outputs(out_dir: Path, rows: list[dict], summary: dict, final: bool) -> None:
    from common.io import atomic_write_json, atomic_write_text
    from experiments.report_montecarlo import format_table

    rows = sorted(rows, key=lambda r: (r["config"], r["controller"], r["trial"]))
    atomic_write_text(out_dir / "trials.csv", rows_to_csv(rows))
    atomic_write_json(out_dir / "summary.json", summary)
    atomic_write_text(out_dir / "summary.txt", format_table(summary) + "\n")
    if final:
        from experiments.report_montecarlo import write_figures

        write_figures(out_dir, rows, summary)


# ----------------------------------------------------------------------------- CLI
def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="run.py montecarlo", description=__doc__.split("\n\n")[0])
    p.add_argument("--controller", default="ibvs", choices=(*CONTROLLERS, "all"))
    p.add_argument("--trials", type=int, default=50, help="random tasks per configuration")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=max(1, (mp.cpu_count() or 1)),
                   help="worker processes (1: run in this process)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="baseline override (scenario key, or faults.intrinsics_error=F, "
                   "target.speed_mps=S)")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=v1,v2,...",
                   help="vary KEY over the values, the others at the baseline (repeatable)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds per trial at most (default: the scenario's)")
    p.add_argument("--stop-after", type=float, default=0.2,
                   help="stop a trial once the error stayed below converge_px this long (s)")
    p.add_argument("--kinematic", action="store_true",
                   help="dynamics-free fast path (simulation.kinematic_loop; pixel noise only)")
    p.add_argument("--out", default="out/montecarlo")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.trials < 1:
        p.error(f"--trials must be >= 1, got {args.trials}")
    if args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    if args.duration is not None and not args.duration > 0:
        p.error(f"--duration must be > 0, got {args.duration}")
    return args


def split_special(items: list[str], source: str) -> tuple[list[str], dict]:
    """Separate the Monte Carlo keys (scalar intrinsics level, target speed) from --set items."""
    from pydrake.common.yaml import yaml_load

    generic, special = [], {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"{source} {item!r}: expected key=value")
        key, raw = (x.strip() for x in item.split("=", 1))
        if key in (INTRINSICS_KEY, SPEED_KEY):
            try:
                v = yaml_load(data=f"v: {raw}")["v"]
            except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
                raise ScenarioError(f"{source} {item!r}: value does not parse: {e}") from e
            if key == INTRINSICS_KEY and isinstance(v, list):
                generic.append(item)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise ScenarioError(f"{source} {item!r}: '{key}' must be a number, got {raw!r}")
            if key == INTRINSICS_KEY and not 0 <= v < 0.5:
                raise ScenarioError(f"{source} {item!r}: '{key}' must be in [0, 0.5)")
            if key == SPEED_KEY and not 0 <= v <= 2.0:
                raise ScenarioError(f"{source} {item!r}: '{key}' must be in [0, 2] m/s")
            special[key] = float(v)
        else:
            generic.append(item)
    return generic, special


def parse_sweep(item: str) -> tuple[str, list]:
    """'KEY=v1,v2,...' -> (KEY, [v1, v2, ...]); values are YAML ([..] lists allowed)."""
    from pydrake.common.yaml import yaml_load

    if "=" not in item:
        raise ScenarioError(f"--sweep {item!r}: expected KEY=v1,v2,...")
    key, raw = (x.strip() for x in item.split("=", 1))
    try:
        values = yaml_load(data=f"v: [{raw}]")["v"]
    except Exception as e:  # noqa: BLE001 - the YAML parser raises several types
        raise ScenarioError(f"--sweep {item!r}: values do not parse: {e}") from e
    if not key or not values:
        raise ScenarioError(f"--sweep {item!r}: expected KEY=v1,v2,...")
    return key, values


def _yaml_value(v) -> str:
    return "[" + ", ".join(_yaml_value(x) for x in v) + "]" if isinstance(v, list) else repr(v)


def make_config(scenario_name: str, base_items: list[str], duration_s: float | None, label: str,
                sweep: tuple[str, object] | None = None) -> Config:
    """Load and validate one configuration's scenario (errors name the --set / --sweep)."""
    from simulation.scenario import load_scenario

    generic, special = split_special(base_items, "--set")
    key = value = None
    if sweep is not None:
        key, value = sweep
        g, sp = split_special([f"{key}={_yaml_value(value)}"], "--sweep")
        generic += g
        special.update(sp)
    duration = [] if duration_s is None else [f"duration_s={duration_s}"]
    s = load_scenario(scenario_name, [*duration, *generic])
    return Config(label=label, scenario=s, intrinsics_level=special.get(INTRINSICS_KEY),
                  speed_mps=special.get(SPEED_KEY), sweep_key=key or "", sweep_value=value,
                  overrides=list(base_items) + ([f"{key}={_yaml_value(value)}"] if key else []))


def make_configs(args: argparse.Namespace) -> list[Config]:
    if not args.sweep:
        return [make_config(args.scenario, args.overrides, args.duration, "baseline")]
    configs = []
    for item in args.sweep:
        key, values = parse_sweep(item)
        for v in values:
            configs.append(make_config(args.scenario, args.overrides, args.duration,
                                       f"{key}={_yaml_value(v)}", (key, v)))
    return configs


def check_controllers(names: list[str], config: Config) -> dict[str, str]:
    """{name: error message} for the controllers that cannot be built on the baseline task."""
    from models.kinematics import PumaKinematics
    from simulation.build import make_law, resolve_task

    kin = PumaKinematics()
    errors = {}
    for name in names:
        s = copy.deepcopy(config.scenario)
        s.controller.name = name
        try:
            make_law(s, resolve_task(s, kin), kin)
        except Exception as e:  # noqa: BLE001 - reported by name, the others still run
            errors[name] = f"{type(e).__name__}: {e}"
    return errors


def check_kinematic(configs: list[Config]) -> None:
    for cfg in configs:
        f = cfg.scenario.faults
        bad = [k for k, v in (("faults.latency_frames", f.latency_frames),
                              ("faults.dropout", f.dropout),
                              ("faults.torque_limit_scale", f.torque_limit_scale - 1.0),
                              ("camera.model", cfg.scenario.camera.model != "projected")) if v]
        if bad:
            raise ScenarioError(f"--kinematic: {', '.join(bad)} ({cfg.label}) are not modelled "
                                "by the kinematic loop; drop --kinematic to use the Drake loop")


def run_jobs(jobs: list[Job], workers: int, progress: bool, on_row) -> None:
    """Run jobs in `workers` processes (spawn: each builds its own PumaKinematics)."""
    bar = tqdm(total=len(jobs), unit="trial", disable=not progress, smoothing=0.05)
    try:
        if workers == 1:
            for job in jobs:
                on_row(run_trial(job))
                bar.update()
            return
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_worker_init) as pool:
            try:
                for row in pool.imap_unordered(run_trial, jobs, chunksize=1):
                    on_row(row)
                    bar.update()
            except BaseException:
                pool.terminate()
                raise
    finally:
        bar.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(list(sys.argv[1:] if argv is None else argv))
    out_dir = Path(args.out)
    try:
        configs = make_configs(args)
        if args.kinematic:
            check_kinematic(configs)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    requested = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    unbuildable = check_controllers(requested, configs[0])
    for name, err in unbuildable.items():
        print(f"error: controller {name!r} cannot be built: {err}", file=sys.stderr)
    controllers = [c for c in requested if c not in unbuildable]
    if not controllers:
        return 2
    family = TrialFamily()
    jobs = [Job(ci, c, i, cfg, family, args.seed, args.stop_after, args.kinematic)
            for ci, cfg in enumerate(configs) for c in controllers for i in range(args.trials)]
    meta = {
        "scenario": args.scenario, "trials_per_config": args.trials, "seed": args.seed,
        "workers": args.workers, "duration_s": configs[0].scenario.duration_s,
        "stop_after_converged_s": args.stop_after,
        "loop": "kinematic" if args.kinematic else "drake", "controllers": controllers,
        "family": asdict(family), "overrides": args.overrides, "sweeps": args.sweep,
        "status": "running", "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    rows: list[dict] = []
    wall0 = time.perf_counter()
    last_write = [wall0]

    def on_row(row: dict) -> None:
        rows.append(row)
        if time.perf_counter() - last_write[0] > 20.0:  # partial results survive a crash
            meta["wall_time_s"] = time.perf_counter() - wall0
            write_outputs(out_dir, rows, build_summary(rows, configs, controllers, meta,
                                                       unbuildable), final=False)
            last_write[0] = time.perf_counter()

    print(f"montecarlo: {len(jobs)} trials ({len(configs)} configuration(s) x "
          f"{len(controllers)} controller(s) x {args.trials}), {args.workers} worker(s), "
          f"{meta['loop']} loop")
    status = "finished"
    try:
        run_jobs(jobs, args.workers, not args.quiet, on_row)
    except KeyboardInterrupt:
        status = "interrupted"
        print(f"interrupted: {len(rows)} of {len(jobs)} trials done; writing them",
              file=sys.stderr)
    meta["status"] = status
    meta["wall_time_s"] = time.perf_counter() - wall0
    summary = build_summary(rows, configs, controllers, meta, unbuildable)
    write_outputs(out_dir, rows, summary, final=True)
    from experiments.report_montecarlo import format_table

    print(format_table(summary))
    print(f"wall time {meta['wall_time_s']:.1f} s; outputs in {out_dir}/")
    if status == "interrupted":
        return 130
    return 1 if unbuildable else 0


if __name__ == "__main__":
    sys.exit(main())
