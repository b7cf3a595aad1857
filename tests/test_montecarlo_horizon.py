"""Monte Carlo final errors at a common horizon (`--stop-after none`) and the true settling time.

Known answers: 'none' parses to no early stop; a trial run with it ends at --duration
exactly, on the Drake loop and the kinematic one, while the default stop ends it earlier;
the true settling time of a posture sequence built from the desired posture (0 px) and the
start posture (99.5 px) is the time of the first desired posture after the last start one;
without faults it is the measured error's time to converge (the same projection of the
same postures); the summary's quantiles of hand-picked rows, a trial that never settled
counting as inf.
"""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

import experiments.montecarlo as mc
from experiments.montecarlo.cli import stop_after_arg
from experiments.montecarlo.judge import frame_postures, true_time_to_converge


@pytest.fixture(scope="module")
def case_study():
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task
    from simulation.scenario import load_scenario

    kin = PumaKinematics()
    s = load_scenario("case_study", [])
    return resolve_task(s, kin), kin, np.asarray(s.task.desired_q, float)


@pytest.mark.parametrize("text, value", [("none", None), ("None", None), (" NONE ", None),
                                         ("0.2", 0.2), ("0", 0.0), ("3600", 3600.0)])
def test_stop_after_takes_seconds_or_none(text, value):
    assert stop_after_arg(text) == value
    assert mc.parse_args(["--stop-after", text]).stop_after == value


@pytest.mark.parametrize("text, says", [("-0.1", "must be a finite number in [0, 3600]"),
                                        ("nan", "must be a finite number"),
                                        ("never", "expected a number, got 'never'")])
def test_stop_after_refuses_anything_else_by_name(text, says):
    with pytest.raises(argparse.ArgumentTypeError, match=says.replace("[", r"\[")) as e:
        stop_after_arg(text)
    assert str(e.value).endswith(" (or 'none': no early stop)")


def test_the_true_settling_time_is_the_first_frame_of_the_last_run_below(case_study):
    task, kin, qd = case_study
    q0 = task.q0
    t = np.array([0.0, 0.02, 0.04, 0.06, 0.08, 0.10])
    # 99.5 px, 99.5, 0, 99.5, 0, 0: below 1 px for good from t = 0.08 s
    q = np.array([q0, q0, qd, q0, qd, qd])
    assert true_time_to_converge(task, kin, q, t) == pytest.approx(0.08, abs=1e-12)
    # ends at the start posture: never settled
    assert true_time_to_converge(task, kin, q[[0, 2, 3]], t[[0, 2, 3]]) is None
    # below from the first frame on: settled at the first time
    assert true_time_to_converge(task, kin, q[[2, 4]], t[[2, 4]]) == pytest.approx(0.04)


def test_frame_postures_are_the_state_samples_at_the_frame_times_and_the_end():
    # a 100 Hz state log whose joint values are their row numbers; frames at 0, 0.02, 0.04
    t_state = np.arange(10) * 0.01
    state = np.repeat(np.arange(10.0)[:, None], 12, axis=1)
    logs = {"state_t": t_state, "state": state, "uv_t": np.array([0.0, 0.02, 0.04])}
    q, t = frame_postures(logs, np.full(6, -1.0), 0.09)
    np.testing.assert_array_equal(q[:, 0], [0, 2, 4, 9])
    np.testing.assert_allclose(t, [0.0, 0.02, 0.04, 0.09])
    assert q.shape == (4, 6)
    # nothing logged: the start posture at the end time
    q, t = frame_postures({"state_t": np.zeros(0), "state": np.zeros((0, 12)),
                           "uv_t": np.zeros(0)}, np.full(6, -1.0), 0.0)
    np.testing.assert_array_equal(q, np.full((1, 6), -1.0))
    np.testing.assert_array_equal(t, [0.0])


def test_the_summary_reports_the_settling_and_stop_times_and_the_measured_p95():
    rows = [{"controller": "ibvs", "status": "converged", "converged": True,
             "final_true_error_px": 0.1, "final_error_px": m, "true_time_to_converge_s": s,
             "end_time_s": e}
            for m, s, e in ((0.7, 0.5, 3.0), (0.9, 1.0, 3.0), (0.6, None, 2.0), (1.2, 0.7, 3.0))]
    st = mc.summarize_rows(rows)
    # inverted CDF of 4 values: p50 the 2nd smallest, p95 the largest
    assert st["true_time_to_converge_s_p50"] == 0.7  # of 0.5, 0.7, 1.0, inf
    assert st["true_time_to_converge_s_p95"] == math.inf  # the trial that never settled
    assert st["end_time_s_p50"] == 3.0  # of 2, 3, 3, 3
    assert st["measured_final_error_px_p95"] == 1.2
    assert st["measured_final_error_px_p50"] == 0.7


def _rows(out):
    with open(out / "trials.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("kinematic", [False, True])
def test_a_run_with_stop_after_none_ends_every_trial_at_the_duration(kinematic, tmp_path):
    flags = ["--controller", "pbvs", "--trials", "2", "--workers", "1", "--quiet",
             "--duration", "1.6", *(["--kinematic"] if kinematic else [])]
    assert mc.main([*flags, "--stop-after", "none", "--out", str(tmp_path / "none")]) == 0
    assert mc.main([*flags, "--out", str(tmp_path / "stop")]) == 0
    horizon = 1.6 - (0.02 if kinematic else 0.0)  # the kinematic log's last frame: (K - 1) T
    fixed, stopped = _rows(tmp_path / "none"), _rows(tmp_path / "stop")
    assert [float(r["end_time_s"]) for r in fixed] == pytest.approx([horizon] * 2, abs=1e-9)
    assert all(float(r["end_time_s"]) < horizon - 0.1 for r in stopped)
    for a, b in zip(fixed, stopped, strict=True):
        # No faults: the measured error is the true one, frame by frame (to the log's
        # one-frame end offset); settled where the measured error converged.
        assert float(a["true_time_to_converge_s"]) == pytest.approx(
            float(a["time_to_converge_s"]), abs=1e-9)
        assert 0.5 < float(a["true_time_to_converge_s"]) < horizon
        # ... and the fixed horizon's error is far below the one when the stop came
        assert float(a["final_true_error_px"]) < 0.5 * float(b["final_true_error_px"])
    meta = json.loads((tmp_path / "none" / "summary.json").read_text())["meta"]
    assert meta["stop_after_converged_s"] is None and meta["duration_s"] == 1.6
    run = json.loads((tmp_path / "none" / "run.json").read_text())["fingerprint"]
    assert run["stop_after_converged_s"] is None
