"""metrics.json's depth errors of a rendered run, from hand-made logs worked by hand:
`depth_relative_error` is the error of the depths the law received (none for the oracle's
exact depths, whichever camera), `detected_depth_relative_error` the rendered camera's own
depths' error (from the depth image, or from the marks' size), whatever the law received."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_mut_run_summary import logs_of

from simulation.metrics import detected_depth_error, received_depth_error
from simulation.simulate import summarize


def rendered_logs(task, detected_off: float = 0.04):
    """Five frames of a rendered run, every mark 0.5 m away: the projection's depths
    (`depth_projected`), the detector's `detected_off` too far on mark 0 of frame 1 and 1 %
    too near on every other mark (`depth_detected`), and the law's `depth` (the oracle's:
    the projection's)."""
    logs = logs_of(task)
    T, N = logs["uv"].shape[0], task.num_points
    logs["depth_projected"] = np.full((T, N), 0.5)
    logs["depth_detected"] = np.full((T, N), 0.495)
    logs["depth_detected"][1, 0] = 0.5 * (1.0 + detected_off)
    logs["depth"] = logs["depth_projected"].copy()
    return logs


def test_oracle_depth_has_no_error_and_the_detected_depth_has_its_own(case_task, kin):
    rendered = dataclasses.replace(case_task, camera_model="rendered")
    logs = rendered_logs(rendered)
    m = summarize(rendered, logs, "ibvs", None, "", 0.08, 1.0, kin)
    assert m["sensing_depth"] == "true"
    assert m["depth_relative_error"] is None  # the law received the exact depths
    # The detector's: 1 % on 39 of the 40 mark views, 4 % on one.
    assert m["detected_depth_relative_error"]["median"] == pytest.approx(0.01, rel=1e-9)
    assert m["detected_depth_relative_error"]["max"] == pytest.approx(0.04, rel=1e-9)
    assert m["detected_depth_relative_error"]["p95"] == pytest.approx(0.01, rel=1e-9)


def test_measured_depth_is_the_detected_depths_error(case_task, kin):
    """sensing.depth: measured without a depth fault: the law received the detector's
    depths (logged as `depth`), so both metrics are their error."""
    measured = dataclasses.replace(case_task, camera_model="rendered", sensing=dataclasses.replace(
        case_task.sensing, depth="measured"))
    logs = rendered_logs(measured, detected_off=0.1)
    logs["depth"] = logs["depth_detected"].copy()
    m = summarize(measured, logs, "ibvs", None, "", 0.08, 1.0, kin)
    assert m["depth_relative_error"]["max"] == pytest.approx(0.1, rel=1e-9)
    assert m["depth_relative_error"]["median"] == pytest.approx(0.01, rel=1e-9)
    assert m["detected_depth_relative_error"] == m["depth_relative_error"]


def test_a_depth_source_is_judged_against_the_truth_it_logged(case_task):
    """With a depth source (another sensing.depth, or a depth fault) `depth_true` is
    logged: the law's depths against it, 20 % off on one mark view here, whatever the
    detector measured; the projected camera has no detector's depths."""
    logs = rendered_logs(case_task)
    logs["depth_true"] = logs["depth_projected"].copy()
    logs["depth"][2, 3] = 0.6
    assert received_depth_error(logs, "estimated")["max"] == pytest.approx(0.2, rel=1e-9)
    assert received_depth_error(logs, "true")["max"] == pytest.approx(0.2, rel=1e-9)
    projected = logs_of(case_task)
    projected["depth"] = np.full((5, case_task.num_points), 0.5)
    assert received_depth_error(projected, "true") is None
    assert detected_depth_error(projected) is None
