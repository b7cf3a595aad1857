"""The stored Monte Carlo runs that README's Robustness table quotes at a common horizon.

Each `docs/results/montecarlo_*_3s.json` / `_5s.json` must be the run its name and the table
say (200 trials of case_study on the Drake loop, `--stop-after none`, the horizon, the seed,
the checkpoint and the faults of the early-stop run it replaces) and hold the table's
figures, copied here by hand from README.md / docs/robustness.md (converged trials, the
noise-free final error p50 / p95 at the horizon, the true settling time p50 / p95). Where
its trials.csv is stored, the rows are the independent reference: every trial that ended
without a runtime fault ran to the horizon, and the summary's counts and quantiles are
the rows' (recomputed here; the summary picks one trial's value, the inverted CDF).
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from common.paths import PROJECT_ROOT
from experiments.montecarlo.stream import read_summary

RESULTS = PROJECT_ROOT / "docs" / "results"
FAULTS = ["faults.pixel_noise_px=0.5", "faults.intrinsics_error=0.05", "faults.latency_frames=1"]


def _ckpt(name: str) -> list[str]:
    return [f"controller.ann.checkpoint=controllers/ann/{name}.pt"]


PBVS_CKPT = "controller.ann.checkpoint=out/train_pbvs/ann.pt"
INF = math.inf
# name: (controller, seed, horizon s, overrides in the early-stop run's order,
#        converged of 200, final error p50 / p95 px, settling p50 / p95 s) -- the docs' table
TABLE = {
    "montecarlo_rives_3s": ("rives", 0, 3, [], 200, 0.000818, 0.00235, 1.34, 1.58),
    "montecarlo_rives_faults_3s": ("rives", 0, 3, FAULTS, 188, 0.0979, 3.28, 1.40, INF),
    "montecarlo_rives_seed1_3s": ("rives", 1, 3, [], 200, 0.000844, 0.00266, 1.34, 1.62),
    "montecarlo_rives_faults_seed1_3s": ("rives", 1, 3, FAULTS, 185, 0.102, 4.05, 1.42, INF),
    "montecarlo_rives_faults_5s": ("rives", 0, 5, FAULTS, 200, 0.0931, 0.141, 1.40, 3.24),
    "montecarlo_rives_faults_seed1_5s": ("rives", 1, 5, FAULTS, 198, 0.0998, 0.146, 1.42, 3.36),
    "montecarlo_ibvs_seed1_3s": ("ibvs", 1, 3, [], 200, 0.000223, 0.000402, 1.04, 1.18),
    "montecarlo_ibvs_faults_seed1_3s": ("ibvs", 1, 3, FAULTS, 200, 0.0954, 0.142, 0.94, 1.10),
    "montecarlo_ann_default_3s": ("ann", 0, 3, [], 200, 0.000819, 0.00234, 1.34, 1.58),
    "montecarlo_ann_default_faults_3s": ("ann", 0, 3, FAULTS, 188, 0.0979, 3.45, 1.42, INF),
    "montecarlo_ann_default_faults_5s": ("ann", 0, 5, FAULTS, 200, 0.0935, 0.141, 1.42, 3.24),
    "montecarlo_ann_default_seed1_3s": ("ann", 1, 3, _ckpt("default"), 200, 0.000836, 0.00261,
                                        1.34, 1.62),
    "montecarlo_ann_default_faults_seed1_3s": ("ann", 1, 3, _ckpt("default") + FAULTS, 183,
                                               0.101, 4.05, 1.42, INF),
    "montecarlo_ann_default_faults_seed1_5s": ("ann", 1, 5, _ckpt("default") + FAULTS,
                                               198, 0.0993, 0.152, 1.42, 3.40),
    "montecarlo_ann_ibvs_taught_3s": ("ann", 0, 3, _ckpt("ibvs_taught"), 200, 0.000212,
                                      0.000375, 1.02, 1.16),
    "montecarlo_ann_ibvs_taught_faults_3s": ("ann", 0, 3, FAULTS + _ckpt("ibvs_taught"), 200,
                                             0.0904, 0.145, 0.94, 1.08),
    "montecarlo_ann_ibvs_taught_seed1_3s": ("ann", 1, 3, _ckpt("ibvs_taught"), 200, 0.000224,
                                            0.000406, 1.04, 1.16),
    "montecarlo_ann_ibvs_taught_faults_seed1_3s": ("ann", 1, 3, _ckpt("ibvs_taught") + FAULTS,
                                                   200, 0.0968, 0.146, 0.94, 1.12),
    "montecarlo_ann_partitioned_taught_3s": ("ann", 0, 3, _ckpt("partitioned_taught"), 200,
                                             0.000218, 0.000377, 1.02, 1.16),
    "montecarlo_ann_partitioned_taught_faults_3s": (
        "ann", 0, 3, _ckpt("partitioned_taught") + FAULTS, 200, 0.116, 0.185, 0.96, 1.10),
    "montecarlo_ann_partitioned_taught_seed1_3s": ("ann", 1, 3, _ckpt("partitioned_taught"),
                                                   200, 0.00023, 0.000403, 1.04, 1.16),
    "montecarlo_ann_partitioned_taught_faults_seed1_3s": (
        "ann", 1, 3, _ckpt("partitioned_taught") + FAULTS, 200, 0.113, 0.177, 0.96, 1.12),
    # PBVS-taught: retrained by `run.py train --config scenarios/training/pbvs.yaml` (not shipped)
    "montecarlo_ann_pbvs_taught_3s": ("ann", 0, 3, [PBVS_CKPT], 200, 0.000216, 0.000377,
                                      1.02, 1.16),
    "montecarlo_ann_pbvs_taught_faults_3s": ("ann", 0, 3, [PBVS_CKPT, *FAULTS], 200, 0.0958,
                                             0.153, 0.94, 1.08),
}
# A trial's end time is the sum of its steps' floating-point times (5 s ends at 5 - 2e-15).
END_TOL_S = 1e-9
WITH_TRIALS = sorted(n for n in TABLE if (RESULTS / f"{n}.trials.csv").is_file())


def _close(got: float, want: float) -> bool:
    """The docs quote 3 significant digits (2 for settling times in s, on 20 ms frames)."""
    if math.isinf(want):
        return math.isinf(got)
    return math.isclose(got, want, rel_tol=5e-3)


@pytest.mark.parametrize("name", list(TABLE))
def test_the_stored_run_is_the_tables_run_at_its_horizon(name):
    controller, seed, horizon, overrides, conv, p50, p95, t50, t95 = TABLE[name]
    summary = read_summary(RESULTS / f"{name}.json")
    meta, stats = summary["meta"], summary["controllers"][controller]
    assert meta["status"] == "finished" and meta["scenario"] == "case_study", name
    assert meta["loop"] == "drake" and meta["controllers"] == [controller], name
    assert meta["stop_after_converged_s"] is None, name  # --stop-after none: a common horizon
    assert meta["duration_s"] == horizon and meta["seed"] == seed, name
    assert meta["overrides"] == overrides and meta["sweeps"] == [], name
    assert meta["trials_per_config"] == stats["trials"] == 200, name
    assert stats["nan_count"] == stats["uncaught_exceptions"] == stats["worker_deaths"] == 0
    assert math.isclose(stats["end_time_s_p50"], horizon, abs_tol=END_TOL_S), name
    assert stats["converged"] == conv, name
    got = (stats["final_error_px_p50"], stats["final_error_px_p95"],
           stats["true_time_to_converge_s_p50"], stats["true_time_to_converge_s_p95"])
    for g, w, what in zip(got, (p50, p95, t50, t95), ("p50", "p95", "settle p50", "settle p95"),
                          strict=True):
        assert _close(g, w), (name, what, g, w)


def test_the_seed_0_runs_keep_their_trials():
    assert len(WITH_TRIALS) >= 10, WITH_TRIALS


@pytest.mark.parametrize("name", WITH_TRIALS)
def test_the_trials_ran_to_the_horizon_and_are_the_summarys(name):
    controller, _, horizon, *_ = TABLE[name]
    stats = read_summary(RESULTS / f"{name}.json")["controllers"][controller]
    with open(RESULTS / f"{name}.trials.csv", newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["controller"] == controller]
    assert sorted(int(r["trial"]) for r in rows) == list(range(200)), name
    # A trial without a runtime fault is 'converged' or 'not_converged' at the time limit.
    assert {r["status"] for r in rows} <= {"converged", "not_converged"}, name
    ends = np.array([float(r["end_time_s"]) for r in rows])
    assert np.all(np.abs(ends - horizon) <= END_TOL_S), (name, ends.min())
    final = np.array([float(r["final_true_error_px"]) for r in rows])
    assert sum(r["converged"] == "True" for r in rows) == stats["converged"], name
    assert int(np.sum(final < 1.0)) == stats["converged"], name  # converged = true error < 1 px
    settle = np.array([float(r["true_time_to_converge_s"] or "inf") for r in rows])
    for x, q, key in ((final, 0.5, "final_error_px_p50"), (final, 0.95, "final_error_px_p95"),
                      (settle, 0.5, "true_time_to_converge_s_p50"),
                      (settle, 0.95, "true_time_to_converge_s_p95")):
        want = float(np.quantile(x, q, method="inverted_cdf"))
        assert stats[key] == want or math.isclose(stats[key], want, rel_tol=1e-12), (name, key)
