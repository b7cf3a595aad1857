"""The studies' names and tables from hand-made inputs: `versus`'s controllers and table, a
run's output folder and title (experiments.runner), and the calibration's error table and
report (experiments.calibrate) on a view displaced by a known amount.

README: a run with --set writes to its own folder (`out/case_study__controller.name=rives/`)
and names the overrides in its titles; `versus --controllers all` runs every law. Written
against surviving mutants of experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from experiments.calibrate import error_table, format_report, sweep_statistics
from experiments.runner import output_label, run_title
from experiments.versus import VersusError, format_table, parse_controllers, table_row
from simulation.calibration import View
from simulation.scenario import CONTROLLERS
from vision.camera import PinholeCamera


def test_the_controllers_of_versus():
    assert parse_controllers(" all ") == list(CONTROLLERS)
    assert parse_controllers("rives,,ibvs ,") == ["rives", "ibvs"]
    for text, what in ((" , ", "at least one"), ("ibvs,ibvs3", r"unknown \['ibvs3'\]"),
                       ("ibvs,rives,ibvs", "lists a controller twice")):
        with pytest.raises(VersusError, match=what):
            parse_controllers(text)


def test_the_versus_table_pads_each_column_to_its_widest_cell():
    m = {"status": "converged", "iterations": 117, "time_to_converge_s": 2.345,
         "peak_joint_speed_rad_s": 0.5, "camera_path_length_m": 0.25,
         "max_camera_retreat_m": 0.0, "final_feature_error_px": 0.123456,
         "peak_torque_Nm": 45.67, "unused": 1}
    rows = [table_row("ibvs", m), table_row("partitioned", dict(m, iterations=None,
                                                                  time_to_converge_s=None))]
    assert rows[0]["controller"] == "ibvs" and "unused" not in rows[0]
    assert rows[0]["phase_switch_time_s"] is None
    lines = format_table(rows, 0.5).splitlines()
    head = ["controller", "status", "iter to 0.5 px", "t to 0.5 px (s)", "peak qdot (rad/s)",
            "cam path (m)", "retreat (m)", "final err (px)", "peak torque (N m)",
            "phase switch (s)"]
    widths = [len("partitioned"), len("converged")] + [len(h) for h in head[2:]]
    assert lines[0] == "  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))
    assert lines[1] == "  ".join("-" * w for w in widths)
    cells = ["ibvs", "converged", "117", "2.35", "0.500", "0.250", "0.000", "0.123", "45.7",
             "-"]
    assert lines[2] == "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True))
    assert lines[3].split()[:4] == ["partitioned", "converged", "-", "-"]
    assert len(lines) == 4


def test_a_run_with_overrides_writes_to_its_own_folder():
    assert output_label("case_study", []) == "case_study"
    assert output_label("case_study", ["controller.name=rives"]) == (
        "case_study__controller.name=rives")
    assert output_label("case_study", ["camera={fx: 900}", "faults.dropout = 0.1"]) == (
        "case_study__camera=-fx-900-__faults.dropout=0.1")
    long = [f"faults.intrinsics_error=[0.1{i}, 0, 0, 0]" for i in range(4)]
    text = "__".join(o.replace(" ", "") for o in long)
    label = output_label("x", long)
    digest = hashlib.sha1(text.encode()).hexdigest()[:8]
    assert label == "x__" + text.replace("[", "-").replace("]", "-")[:71] + "-" + digest
    assert len(label) == len("x__") + 80
    exactly = ["a=" + "b" * 78]  # 80 characters: kept whole
    assert output_label("x", exactly) == "x__" + exactly[0]
    assert run_title("case_study", []) == "case_study"
    assert run_title("case_study", ["a=1", "b=2"]) == "case_study (a=1, b=2)"


CAM = PinholeCamera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)


def view(dfx=0.0, dcy=0.0, dp_mm=0.0, angle_deg=0.0, reproj=0.25):
    """A view whose estimate is off the truth by known amounts: fx by dfx, cy by dcy (px),
    the position by dp_mm along x, the rotation by angle_deg about z."""
    X_WC = np.eye(4)
    X_WC[:3, 3] = [0.1, 0.2, 0.3]
    K = np.array([[800.0 + dfx, 0.5, 320.0], [0.0, 800.0, 240.0 + dcy], [0.0, 0.0, 1.0]])
    a = np.deg2rad(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    p = X_WC[:3, 3] + [dp_mm * 1e-3, 0, 0]
    return View(q=np.zeros(6), X_WC=X_WC, K=K, R_CW=R, p_WC=p, reprojection_px=reproj)


def test_the_calibration_errors_of_a_known_displacement_in_their_units():
    e = view(dfx=8.0, dcy=-2.4, dp_mm=1.5, angle_deg=0.5).errors(CAM)
    assert e["fx_rel"] == pytest.approx(0.01) and e["fy_rel"] == 0.0
    assert e["cy_rel"] == pytest.approx(-0.01) and e["cx_rel"] == 0.0
    assert e["rotation_deg"] == pytest.approx(0.5)
    assert e["position_mm"] == pytest.approx(1.5)
    assert e["skew_px"] == 0.5 and e["reprojection_px"] == 0.25
    table = error_table([view(dfx=8.0), view(dfx=-16.0), view(dfx=4.0)], CAM)
    assert table["fx_rel"] == {"median_abs": pytest.approx(0.01), "max_abs": pytest.approx(0.02)}
    stats = sweep_statistics({"lsq": {0.5: {"fx_rel": [0.01, -0.02, 0.03, 0.0, 0.04,
                                                       0.05, -0.2, 0.07, 0.08, 0.09, 0.1]}}})
    st = stats["lsq"][0.5]["fx_rel"]
    assert st["median_abs"] == pytest.approx(0.05)
    assert st["p90_abs"] == pytest.approx(0.1)  # |.|: 0 .. 0.1 and 0.2; the 10th of 11


def test_the_calibration_report_states_the_errors_in_percent_degrees_and_mm():
    views = [view(dfx=8.0, dp_mm=1.5, angle_deg=0.5), view(dcy=-2.4)]
    cal = PinholeCamera(fx=804.0, fy=800.0, cx=320.0, cy=238.8, width=640, height=480)
    st = {k: {"median_abs": v} for k, v in (("fx_rel", 0.01), ("fy_rel", 0.0),
                                            ("cx_rel", 0.0), ("cy_rel", 0.005),
                                            ("rotation_deg", 0.25), ("position_mm", 0.75))}
    lines = format_report("case_study", 0.5, "lsq", views, CAM, cal, {"lsq": {0.5: st}})
    lines = lines.splitlines()
    assert lines[0] == "calibration of case_study: 2 views, noise 0.5 px, method lsq"
    assert lines[2] == "   0    1.000    0.000    0.000    0.000    0.500     1.50     0.250"
    assert lines[3] == "   1    0.000    0.000    0.000   -1.000    0.000     0.00     0.250"
    assert lines[4] == ("calibrated camera (median of the views): fx 804.00 (true 800.00), "
                        "fy 800.00 (true 800.00), cx 320.00 (true 320.00), cy 238.80 (true "
                        "240.00)")
    assert lines[-1] == "lsq        0.50   1.000   0.000   0.000   0.500   0.2500   0.750"
