"""Statistics of the trials: per controller over all trials, and per configuration."""

from __future__ import annotations

import numpy as np

from experiments.montecarlo.trials import Config

# Statuses counted as uncaught exceptions: an exception inside a Drake system (simulate_task's
# 'error') or anywhere else in the trial ('exception'). A trial whose worker process died
# (the executor's report) has status 'worker_died', counted apart.
EXCEPTION_STATUSES = ("error", "exception")
WORKER_DIED_STATUS = "worker_died"
# Per-controller figures that are timings, not results (they differ between runs).
VOLATILE_STATS = ("wall_time_s_mean",)


def _quantile(x: np.ndarray, q: float) -> float | None:
    x = np.asarray([v for v in x if v is not None and not np.isnan(v)], float)
    if len(x) == 0:
        return None
    return float(np.quantile(x, q, method="inverted_cdf"))


def _or_inf(v) -> float:
    return np.inf if v is None else float(v)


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
    conv = [r for r in rows if r.get("converged")]
    its = [r["iterations"] for r in conv if r.get("iterations") is not None]
    times = [r["time_to_converge_s"] for r in conv if r.get("time_to_converge_s") is not None]
    final = np.array([r.get("final_true_error_px", np.inf) for r in rows], float)
    measured = np.array([r.get("final_error_px", np.inf) for r in rows], float)
    # The true settling time of every trial; one that never settled (or did not say) is inf.
    settle = np.array([_or_inf(r.get("true_time_to_converge_s")) for r in rows], float)
    ends = np.array([_or_inf(r.get("end_time_s")) for r in rows], float)
    sat = [r.get("torque_saturation_fraction", 0.0) for r in rows if "status" in r]
    return {
        "trials": n,
        "converged": len(conv),
        "convergence_rate": len(conv) / n if n else None,
        "final_error_px_p50": _quantile(final, 0.5),
        "final_error_px_p95": _quantile(final, 0.95),
        "measured_final_error_px_p50": _quantile(measured, 0.5),
        "measured_final_error_px_p95": _quantile(measured, 0.95),
        "true_time_to_converge_s_p50": _quantile(settle, 0.5),
        "true_time_to_converge_s_p95": _quantile(settle, 0.95),
        "end_time_s_p50": _quantile(ends, 0.5),  # when the trials stopped (s)
        "iterations_to_converge_median": float(np.median(its)) if its else None,
        "time_to_converge_s_median": float(np.median(times)) if times else None,
        "nan_count": int(sum(bool(r.get("nan")) for r in rows)),
        "uncaught_exceptions": int(sum(st in EXCEPTION_STATUSES for st in status)),
        "worker_deaths": int(sum(st == WORKER_DIED_STATUS for st in status)),
        "failures": dict(sorted(failures.items())),
        "fault_flags": dict(sorted(flags.items())),
        "torque_saturation_fraction_mean": float(np.mean(sat)) if sat else 0.0,
        "wall_time_s_mean": float(np.mean([r.get("wall_time_s", 0.0) for r in rows]))
        if n else 0.0,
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


