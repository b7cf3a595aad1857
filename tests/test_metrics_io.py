"""Run metrics on hand-made logs, atomic writers, and run.py's exit codes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import run
from common.io import atomic_write, atomic_write_json
from controllers.base import DIAG_INDEX, DIAGNOSTICS, Fault
from simulation.metrics import (
    feature_error_px,
    first_fault_times,
    growing_run,
    path_length,
    time_to_converge,
)
from simulation.scenario import load_scenario


def test_feature_error_is_rms_over_visible_marks():
    uv_d = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    uv = (uv_d + np.array([[3.0, 4.0], [0.0, 0.0], [100.0, 0.0]])).reshape(1, -1)
    vis = np.array([[1, 1, 0]])
    np.testing.assert_allclose(feature_error_px(uv, uv_d, vis), [np.sqrt(25.0 / 2)])
    assert feature_error_px(uv, uv_d, np.zeros((1, 3)))[0] == np.inf  # none visible: no NaN
    assert feature_error_px(np.zeros((0, 6)), uv_d, np.zeros((0, 3))).shape == (0,)


def test_time_to_converge_requires_staying_below():
    t = np.arange(6) * 0.1
    assert time_to_converge(t, np.array([5, 0.5, 2, 0.9, 0.8, 0.7]), 1.0) == pytest.approx(0.3)
    assert time_to_converge(t, np.array([5, 4, 3, 2, 1.5, 1.2]), 1.0) is None
    assert time_to_converge(t, np.array([5, 4, 3, 2, 1.5, 0.2]), 1.0) == pytest.approx(0.5)


def test_growing_run_path_length_and_fault_times():
    assert growing_run(np.array([3.0, 2.0, 2.5, 3.0, 4.0])) == 3
    assert growing_run(np.array([3.0, 2.0])) == 0
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1.0]])) == pytest.approx(6.0)
    d = np.zeros((4, len(DIAGNOSTICS)))
    d[2:, DIAG_INDEX["faults"]] = int(Fault.SINGULAR | Fault.JOINT_LIMIT)
    d[3, DIAG_INDEX["faults"]] = int(Fault.SINGULAR)
    out = first_fault_times(np.arange(4) * 0.02, d)
    assert out["singular"] == {"first_time_s": pytest.approx(0.04), "frames": 2}
    assert out["joint_limit"]["frames"] == 1 and "target_lost" not in out


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "metrics.json"
    atomic_write_json(path, {"status": "converged", "x": np.float64(1.5), "bad": np.nan})
    assert json.loads(path.read_text()) == {"status": "converged", "x": 1.5, "bad": None}
    mode = path.stat().st_mode & 0o777
    assert mode & 0o044, "finished outputs are readable by others (umask permitting)"

    def explode(p):
        p.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, explode)
    assert json.loads(path.read_text())["status"] == "converged"
    assert sorted(os.listdir(tmp_path)) == ["metrics.json"], "no temporary file is left"


def test_run_exit_codes(tmp_path, capsys):
    out = str(tmp_path)
    assert run.main(["case_study", "--no-meshcat", "--out", out, "--set", "duration_s=2"]) == 0
    # A run with overrides writes to its own folder, named after them, with the scenario used.
    run2 = tmp_path / "case_study__duration_s=2"
    assert json.loads((run2 / "metrics.json").read_text())["converged"]
    assert load_scenario(str(run2 / "scenario.yaml")).duration_s == 2.0
    # Ran, but too short to converge: exit 1, and metrics.json says so.
    assert run.main(["case_study", "--no-meshcat", "--out", out, "--set", "duration_s=0.2"]) == 1
    m = json.loads((tmp_path / "case_study__duration_s=0.2" / "metrics.json").read_text())
    assert m["status"] == "not_converged" and not m["converged"]
    assert not (tmp_path / "case_study").exists()  # the plain scenario's folder is untouched
    capsys.readouterr()
    assert run.main(["case_study", "--no-meshcat", "--set", "camera.fx=abc"]) == 2
    assert "camera.fx" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run.main(["case_study", "--no-meshcat", "--serve"])


def test_summary_names_each_fault_with_its_time_and_marks_the_expected_one():
    """An epipolar_degenerate first raised after convergence (zero baseline at the goal) is
    marked expected; the same fault before convergence, or another fault, is not."""
    from experiments.report import faults_line

    m = {"time_to_converge_s": 1.64,
         "faults": {"epipolar_degenerate": {"first_time_s": 2.86, "frames": 107},
                    "few_visible": {"first_time_s": 0.5, "frames": 3}}}
    assert faults_line(m) == ("epipolar_degenerate from 2.86 s (after converging: zero "
                              "baseline, F undefined; expected), few_visible from 0.50 s")
    early = dict(m, faults={"epipolar_degenerate": {"first_time_s": 1.0, "frames": 5}})
    assert faults_line(early) == "epipolar_degenerate from 1.00 s"
    never = dict(m, time_to_converge_s=None)
    assert "expected" not in faults_line(never)
    assert faults_line(dict(m, faults={})) == "none"
