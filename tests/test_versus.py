"""`run.py versus`: controllers from the same start, one table."""

from __future__ import annotations

import json

import numpy as np

from experiments import versus


def test_versus_ibvs_rives_short_run_writes_table(tmp_path, capsys):
    out = tmp_path / "vs"
    rc = versus.main(["--controllers", "ibvs,rives", "--scenario", "case_study", "--out", str(out),
                      "--duration", "0.3", "--no-meshcat", "--no-progress"])
    assert rc == 1  # neither converged in 0.3 s: the exit code says so
    table = json.loads((out / "versus.json").read_text())
    rows = {r["controller"]: r for r in table["rows"]}
    assert set(rows) == {"ibvs", "rives"}
    for r in rows.values():
        assert r["status"] == "not_converged"  # 0.3 s is too short to reach 1 px
        assert r["iterations"] is None and r["time_to_converge_s"] is None
        assert r["peak_joint_speed_rad_s"] > 0 and r["camera_path_length_m"] > 0
        assert r["peak_torque_Nm"] > 0
    # IBVS (gain 4, T = 20 ms) shrinks the error by 1 - gain T = 0.92 per frame: after the
    # 15 frames of 0.3 s, 99.5 px x 0.92^15 = 28.5 px in the kinematic loop. The torque loop
    # lags at first and then runs ~15 % below that curve (test_servo_loop); at 0.3 s it is
    # between the two, measured 28.0 px (-1.8 %). Bound: +-10 % of 28.5 px, which a gain
    # 10 % off (32.6 px or 24.7 px) already leaves.
    assert abs(rows["ibvs"]["final_feature_error_px"] - 99.5 * 0.92**15) < 0.1 * 99.5 * 0.92**15
    # RIVES spends these 0.3 s in phase 1, rotating about the camera centre: the centre moves
    # < 1 mm (measured 0.7 mm, from the arm's tracking error) against IBVS's 36 mm, and the
    # error is the rotation's share of it: measured 33.6 px; bound +-10 %.
    assert rows["rives"]["phase_switch_time_s"] is None
    assert rows["rives"]["camera_path_length_m"] < 1e-3 < rows["ibvs"]["camera_path_length_m"]
    assert 0.9 * 33.6 < rows["rives"]["final_feature_error_px"] < 1.1 * 33.6
    assert rows["ibvs"]["phase_switch_time_s"] is None
    np.testing.assert_allclose(table["q0"], [-0.04, 0.65, -2.94, 0.10, -0.42, 1.8708])
    assert (out / "versus.png").stat().st_size > 10_000
    assert (out / "rives" / "epipolar_lines.png").is_file()
    printed = capsys.readouterr().out
    assert "ibvs" in printed and "rives" in printed and "peak qdot" in printed


def test_versus_missing_ann_checkpoint_fails_clearly(tmp_path, capsys):
    rc = versus.main(["--controllers", "ibvs,ann", "--out", str(tmp_path),
                      "--set", f"controller.ann.checkpoint={tmp_path / 'none.pt'}"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "controller ann: checkpoint" in err and "none.pt" in err and "run.py train" in err
    assert not (tmp_path / "versus.json").exists()  # failed before simulating anything


def test_versus_rejects_unknown_controller(capsys):
    assert versus.main(["--controllers", "ibvs,pid"]) == 2
    assert "unknown ['pid']" in capsys.readouterr().err
