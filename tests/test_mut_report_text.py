"""The printed one-screen summary and the Monte Carlo table, line by line, from metrics
written by hand (experiments.report.format_summary, experiments.report_montecarlo).

Every figure below is the hand-made input formatted as README's "Running things" says the
summary reads (status, feature error, time to converge and first time below the threshold,
iterations, peak torque, saturation, joint limits, faults, depth, tracking lag, wall time and
real-time factor). Written against surviving mutants of experiments/ (docs/mutation.md).
"""

from __future__ import annotations

from experiments.report import faults_line, format_summary
from experiments.report_montecarlo import format_rows, format_table


def metrics(**kw) -> dict:
    m = {
        "controller": "rives", "seed": 7, "status": "converged", "message": "converged",
        "initial_feature_error_px": 123.456, "final_feature_error_px": 0.12345,
        "time_to_converge_s": 2.345, "first_below_threshold_s": 1.5, "iterations": 117,
        "converge_px": 0.5, "peak_torque_Nm": 45.67, "torque_saturation_fraction": 0.125,
        "peak_joint_speed_rad_s": 1.2345, "camera_path_length_m": 0.45678,
        "joint_limit_violated": False,
        "faults": {"damping": {"first_time_s": 0.5, "frames": 3},
                   "epipolar_degenerate": {"first_time_s": 2.4, "frames": 10}},
        "wall_time_s": 3.5, "end_time_s": 7.0, "real_time_factor": 2.0,
    }
    m.update(kw)
    return m


def test_the_summary_lines_are_the_metrics_formatted():
    lines = format_summary("case_study", metrics()).splitlines()
    assert lines == [
        "scenario            case_study",
        "controller          rives (seed 7)",
        "status              converged",
        "feature error       123.5 px -> 0.123 px (RMS over marks)",
        "time to converge    2.35 s (117 iterations; below 0.5 px from then on)",
        "first below 0.5 px  1.50 s",
        "peak torque         45.7 N m (saturated 12.5% of the time)",
        "peak joint speed    1.23 rad/s",
        "camera path         0.457 m",
        "joint limits        respected",
        "faults              damping from 0.50 s, epipolar_degenerate from 2.40 s (after "
        "converging: zero baseline, F undefined; expected)",
        "wall time           3.50 s for 7.00 sim s (real-time factor 2.00)",
    ]


def test_the_optional_lines_appear_with_their_metrics():
    m = metrics(status="diverged", message="error grew 25 frames", time_to_converge_s=None,
                first_below_threshold_s=None, iterations=None, joint_limit_violated=True,
                faults={}, real_time_factor=None, tracking_lag_px=1.234,
                controller_parameters=["ibvs.gain 4 (scenario)"], camera_renderer="vtk",
                camera_look="bright", camera_renderer_reason="asked for", sensing_depth="estimated",
                depth_relative_error={"median": 0.01234, "p95": 0.05678},
                depth_estimate_failed_frames=3)
    lines = format_summary("x", m).splitlines()
    assert lines[2] == "status              diverged (error grew 25 frames)"
    assert lines[4] == "time to converge    - (- iterations; below 0.5 px from then on)"
    assert lines[5] == "first below 0.5 px  -"
    assert lines[9] == "joint limits        VIOLATED"
    assert lines[10] == "faults              none"
    assert lines[11] == ("depth               estimated, relative error median 1.23 %, "
                         "p95 5.68 %, 3 frames without a pose (fallback)")
    assert lines[12] == "parameter           ibvs.gain 4 (scenario)"
    assert lines[13] == "tracking lag        1.23 px (max over the last half)"
    assert lines[14] == "rendered camera     vtk (asked for), look bright"
    assert lines[15] == "wall time           3.50 s for 7.00 sim s (real-time factor 0.00)"
    assert len(lines) == 16


def test_the_depth_line_of_the_oracle_and_of_a_source_without_an_error():
    oracle = format_summary("x", metrics(sensing_depth="true",
                                         depth_relative_error={"median": 0.0, "p95": 0.0}))
    assert "depth               true (the simulator's exact depths: an oracle)\n" in oracle
    desired = format_summary("x", metrics(sensing_depth="desired", depth_relative_error=None))
    assert "depth               desired\n" in desired
    assert "depth" not in format_summary("x", metrics()).replace("degenerate", "")


def test_a_fault_raised_before_converging_is_not_marked_expected():
    m = metrics(time_to_converge_s=2.4000000001)  # raised 1e-10 s before: still expected
    assert "(after converging" in faults_line(m)
    m = metrics(time_to_converge_s=2.41)
    assert faults_line(m) == "damping from 0.50 s, epipolar_degenerate from 2.40 s"
    m = metrics(faults={"target_lost": {}, "damping": 1})  # no first time known
    assert faults_line(m) == "damping, target_lost"


def stats(**kw) -> dict:
    st = {"trials": 20, "convergence_rate": 0.85, "final_error_px_p50": 0.1234,
          "final_error_px_p95": 1.5, "measured_final_error_px_p50": 0.25,
          "iterations_to_converge_median": 41.6, "true_time_to_converge_s_p50": 0.816,
          "nan_count": 0, "uncaught_exceptions": 1,
          "worker_deaths": 2, "failures": {"diverged": 2, "exception": 1},
          "fault_flags": {"damping": 4}}
    st.update(kw)
    return st


def test_the_monte_carlo_rows_hold_each_column_at_its_width():
    head, row, flags, unbuilt = format_rows({"ibvs": stats(), "ann": {"error": "no file"}})
    assert head.split() == ["controller", "trials", "conv", "true", "p50", "px", "true", "p95",
                            "px", "meas", "p50", "px", "iters", "p50", "settle", "p50",
                            "NaN", "exc", "died", "failures"]
    assert row == ("ibvs" + " " * 6 + "".join(f"{c:>13s}" for c in (
        "20", "85.0%", "0.123", "1.5", "0.25", "42", "0.82", "0", "1", "2"))
        + "  diverged 2, exception 1")
    assert flags == " " * 10 + "  trials with runtime faults: damping 4"
    assert unbuilt == "ann" + " " * 7 + "  NOT BUILT: no file"
    (_, none_row) = format_rows({"rives": stats(final_error_px_p50=None, failures={},
                                                fault_flags={})})
    assert none_row.split()[3] == "-" and none_row.endswith("  none")


def test_the_table_pools_then_lists_each_configuration():
    meta = {"scenario": "case_study", "loop": "kinematic", "seed": 3, "trials_per_config": 20,
            "workers": None, "status": "complete", "wall_time_s": 12.345}
    one = {"meta": meta, "controllers": {"ibvs": stats()},
           "configs": [{"label": "base", "overrides": ["faults.dropout=0.1"],
                        "controllers": {"ibvs": stats()}}]}
    lines = format_table(one).splitlines()
    assert lines[0] == ("Monte Carlo on case_study (kinematic loop, seed 3, 20 trials per "
                        "configuration, backend local, all worker(s), status complete, "
                        "wall 12.3 s)")
    assert lines[1] == "overrides: faults.dropout=0.1"
    assert len(lines) == 5  # header, overrides, the column heads, the row, its faults
    two = dict(one, configs=[{"label": "p=0", "overrides": [],
                              "controllers": {"ibvs": stats(trials=5)}},
                             {"label": "p=1", "overrides": [],
                              "controllers": {"ibvs": stats(trials=7)}}])
    lines = format_table(dict(two, meta=dict(meta, backend="ray", workers=4))).splitlines()
    assert "backend ray, 4 worker(s)" in lines[0]
    assert lines[1] == "all configurations pooled:"
    assert lines[3].split()[1] == "20"
    assert lines[5:7] == ["", "[p=0]"]
    assert lines[8].split()[1] == "5"
    assert lines[10:12] == ["", "[p=1]"]
    assert lines[13].split()[1] == "7"
