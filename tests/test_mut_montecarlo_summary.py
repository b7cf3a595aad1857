"""The Monte Carlo statistics of hand-made trial rows, computed by hand.

`summarize_rows` and `build_summary` (experiments.montecarlo.summary) are pure functions of
the rows; each figure below was worked out on paper from the six rows (written against
surviving mutants of experiments/, docs/mutation.md).
"""

from __future__ import annotations

import math

import pytest

from experiments.montecarlo.summary import _quantile, build_summary, summarize_rows
from experiments.montecarlo.trials import Config
from simulation.scenario import Scenario


def rows_of(controller: str = "ibvs", config: str = "a") -> list[dict]:
    base = {"controller": controller, "config": config}
    return [
        # converged, true error below the threshold
        {**base, "trial": 0, "status": "converged", "converged": True, "iterations": 10,
         "time_to_converge_s": 0.2, "final_true_error_px": 0.1, "final_error_px": 0.3,
         "torque_saturation_fraction": 0.0, "wall_time_s": 1.0, "faults": {}, "nan": False},
        # the measured error converged, the true one did not
        {**base, "trial": 1, "status": "converged", "converged": False, "iterations": 5,
         "time_to_converge_s": 0.1, "final_true_error_px": 2.0, "final_error_px": 0.5,
         "torque_saturation_fraction": 0.5, "wall_time_s": 3.0, "faults": {"damping": 0.1}},
        # an exception in the trial: no figures at all
        {**base, "trial": 2, "status": "exception", "converged": False, "message": "boom"},
        # the worker died
        {**base, "trial": 3, "status": "worker_died", "converged": False},
        # an exception inside a Drake system, with NaN in the logs
        {**base, "trial": 4, "status": "error", "converged": False, "final_true_error_px": 5.0,
         "final_error_px": 6.0, "torque_saturation_fraction": 0.25, "nan": True,
         "faults": {"damping": 0.2, "target_lost": 0.3}},
        # ran to the time limit, judged converged on the true error
        {**base, "trial": 5, "status": "not_converged", "converged": True, "iterations": 30,
         "time_to_converge_s": 0.6, "final_true_error_px": 0.4, "final_error_px": 0.2,
         "torque_saturation_fraction": 0.0, "faults": None},
    ]


def test_the_statistics_of_six_rows_are_the_hand_computed_ones():
    st = summarize_rows(rows_of())
    assert st["trials"] == 6
    assert st["converged"] == 2
    assert st["convergence_rate"] == pytest.approx(2 / 6)
    # true final errors 0.1, 2.0, inf, inf, 5.0, 0.4 (a trial without one counts as inf):
    # sorted 0.1 0.4 2.0 5.0 inf inf; the inverted-CDF median is the 3rd, the 95 % the 6th
    assert st["final_error_px_p50"] == pytest.approx(2.0)
    assert st["final_error_px_p95"] == math.inf
    # measured 0.3 0.5 inf inf 6.0 0.2 -> 0.2 0.3 0.5 6 inf inf: the 3rd
    assert st["measured_final_error_px_p50"] == pytest.approx(0.5)
    # only the converged trials' iterations and times: (10, 30) and (0.2, 0.6)
    assert st["iterations_to_converge_median"] == pytest.approx(20.0)
    assert st["time_to_converge_s_median"] == pytest.approx(0.4)
    assert st["nan_count"] == 1
    assert st["uncaught_exceptions"] == 2  # 'exception' and 'error'
    assert st["worker_deaths"] == 1
    assert st["failures"] == {"error": 1, "exception": 1, "true_error_above_threshold": 1,
                              "worker_died": 1}
    assert list(st["failures"]) == sorted(st["failures"])
    assert st["fault_flags"] == {"damping": 2, "target_lost": 1}
    assert st["torque_saturation_fraction_mean"] == pytest.approx(0.75 / 6)
    assert st["wall_time_s_mean"] == pytest.approx(4.0 / 6)


def test_no_rows_and_no_converged_rows_give_none_not_an_error():
    st = summarize_rows([])
    assert st["trials"] == 0 and st["converged"] == 0
    assert st["convergence_rate"] is None
    assert st["final_error_px_p50"] is None and st["iterations_to_converge_median"] is None
    assert st["torque_saturation_fraction_mean"] == 0.0 and st["wall_time_s_mean"] == 0.0
    failed = summarize_rows(rows_of()[2:5])
    assert failed["converged"] == 0 and failed["convergence_rate"] == 0.0
    assert failed["iterations_to_converge_median"] is None
    assert failed["time_to_converge_s_median"] is None


def test_the_quantile_is_the_inverted_cdf_over_the_finite_and_infinite_values():
    # inverted CDF: the smallest x with F(x) >= q; linear interpolation would give 2.5
    assert _quantile([1.0, 2.0, 3.0, 4.0], 0.5) == 2.0
    assert _quantile([4.0, 1.0, 3.0, 2.0], 0.75) == 3.0
    assert _quantile([None, float("nan"), 1.0, 2.0, 3.0], 0.5) == 2.0  # None, NaN dropped
    assert _quantile([None, float("nan")], 0.5) is None
    assert _quantile([], 0.5) is None


def test_each_configuration_gets_its_own_rows_and_each_controller_all_of_its_own():
    s = Scenario()
    a = Config("a", s, sweep_key="faults.pixel_noise_px", sweep_value=0.0,
               overrides=["faults.pixel_noise_px=0"])
    b = Config("b", s, sweep_key="faults.pixel_noise_px", sweep_value=1.0,
               overrides=["faults.pixel_noise_px=1"])
    rows = (rows_of("ibvs", "a")[:2] + rows_of("ibvs", "b")[2:]
            + rows_of("rives", "a")[:1] + rows_of("rives", "b")[:1])
    summary = build_summary(rows, [a, b], ["ibvs", "rives"], {"seed": 3},
                            {"ann": "no checkpoint"})
    assert summary["meta"] == {"seed": 3}
    ctl = summary["controllers"]
    assert ctl["ibvs"]["trials"] == 6 and ctl["ibvs"]["converged"] == 2
    assert ctl["rives"]["trials"] == 2 and ctl["rives"]["converged"] == 2
    assert ctl["ann"] == {"error": "no checkpoint"}
    ca, cb = summary["configs"]
    assert (ca["label"], ca["sweep_key"], ca["sweep_value"], ca["overrides"]) == (
        "a", "faults.pixel_noise_px", 0.0, ["faults.pixel_noise_px=0"])
    assert (cb["label"], cb["sweep_value"], cb["overrides"]) == (
        "b", 1.0, ["faults.pixel_noise_px=1"])
    # config a: ibvs rows 0, 1 (one converged); config b: ibvs rows 2..5 (one converged)
    assert ca["controllers"]["ibvs"]["trials"] == 2
    assert ca["controllers"]["ibvs"]["convergence_rate"] == pytest.approx(0.5)
    assert cb["controllers"]["ibvs"]["trials"] == 4
    assert cb["controllers"]["ibvs"]["uncaught_exceptions"] == 2
    assert ca["controllers"]["ibvs"]["uncaught_exceptions"] == 0
    assert ca["controllers"]["rives"]["trials"] == 1 == cb["controllers"]["rives"]["trials"]
    assert set(ca["controllers"]) == {"ibvs", "rives"}
