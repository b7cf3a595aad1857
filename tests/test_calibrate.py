"""Calibration in the loop (experiments.calibrate) against the true camera and arm poses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.calibrate import main
from simulation.build import controller_camera, make_law, resolve_task
from simulation.calibration import (
    INTRINSICS,
    calibrated_camera,
    calibration_views,
    rig_points,
)
from simulation.scenario import ScenarioError, load_scenario, true_camera
from simulation.simulate import simulate_task


def test_rig_is_two_orthogonal_planes_not_coplanar():
    p = rig_points()
    on_xz = p[:, 1] == 0
    on_yz = p[:, 0] == 0
    assert np.all(on_xz | on_yz) and on_xz.sum() == on_yz.sum() == len(p) // 2
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    assert s[2] > 0.1 * s[0]  # well away from coplanar: a projection matrix is determined


@pytest.mark.parametrize("method", ["lsq", "dlt"])
def test_noise_free_views_recover_the_truth(case_study, kin, method):
    cam = true_camera(case_study)
    views = calibration_views(case_study, kin, poses=3, noise_px=0.0, method=method)
    for v in views:
        # Truth: the scenario's intrinsics and PumaKinematics' camera pose at that posture.
        np.testing.assert_allclose(v.X_WC, kin.X_WC(v.q), atol=1e-12)
        e = v.errors(cam)
        for k in INTRINSICS:
            assert abs(e[k + "_rel"]) < 1e-7, (k, e)
        assert e["rotation_deg"] < 1e-6 and e["position_mm"] < 1e-5
        assert abs(e["skew_px"]) < 1e-5 and e["reprojection_px"] < 1e-6


def test_errors_under_half_a_pixel_of_noise_are_small_and_grow_with_noise(case_study, kin):
    cam = true_camera(case_study)

    def median_errors(noise):
        views = calibration_views(case_study, kin, poses=8, noise_px=noise, method="dlt")
        errs = [v.errors(cam) for v in views]
        return {k: np.median([abs(e[k]) for e in errs]) for k in errs[0]}

    e05, e2 = median_errors(0.5), median_errors(2.0)
    assert max(e05[k + "_rel"] for k in INTRINSICS) < 0.03
    assert e05["rotation_deg"] < 1.0 and e05["position_mm"] < 10.0
    assert 0.3 < e05["reprojection_px"] / 0.5 < 1.5  # residual at the noise level
    assert e2["position_mm"] > e05["position_mm"] and e2["rotation_deg"] > e05["rotation_deg"]


def test_calibrated_camera_is_deterministic_from_the_seed(case_study, kin):
    a = calibrated_camera(case_study, kin)
    b = calibrated_camera(case_study, kin)
    assert a == b
    other = load_scenario("case_study", ["seed=5"])
    c = calibrated_camera(other, kin)
    assert c != a
    truth = true_camera(case_study)
    for cam in (a, c):
        for k in INTRINSICS:
            assert abs(getattr(cam, k) / getattr(truth, k) - 1.0) < 0.05
        assert (cam.width, cam.height) == (truth.width, truth.height)


def test_a_calibrated_scenario_servoes_on_the_estimate_and_converges(kin):
    s = load_scenario("case_study", ["controller.intrinsics=calibrated", "duration_s=3.0"])
    task = resolve_task(s, kin)
    est = calibrated_camera(s, kin)
    assert controller_camera(s, task) == est != task.camera
    law = make_law(s, task, kin)
    assert law.camera == est
    r = simulate_task(task, law, stop_after_converged_s=0.1, kinematics=kin)
    assert r.status == "converged", r.message


def test_cli_writes_table_json_and_figure(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["--poses", "3", "--trials", "1", "--noise", "0.25", "--seed", "2",
                 "--out", str(out), "--quiet"]) == 0
    d = json.loads((out / "calibration.json").read_text())
    assert d["poses"] == 3 and d["noise_px"] == 0.25 and d["seed"] == 2 and len(d["views"]) == 3
    assert set(d["sweep"]) == {"lsq", "dlt"}
    assert d["sweep"]["dlt"]["0.0"]["fx_rel"]["median_abs"] < 1e-8
    assert (out / "calibration_errors.png").read_bytes()[:4] == b"\x89PNG"
    text = capsys.readouterr().out
    assert "calibrated camera" in text and "fx" in text


def test_a_rig_the_camera_cannot_see_is_a_clear_error(kin):
    s = load_scenario("case_study", ["calibration.rig_distance_m=0.2"])
    with pytest.raises(ScenarioError, match="see the whole rig"):
        calibration_views(s, kin)
