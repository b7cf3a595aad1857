"""The calibration rig, its placement, the views' postures and the median of the views, by
hand (simulation.calibration; the procedure of README's `run.py calibrate`, chapter Sec.
2.1). Written against surviving mutants of simulation/ (docs/mutation.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from simulation.calibration import (
    View,
    calibration_views,
    intrinsics_from_views,
    rig_points,
    rig_pose_in_camera,
)
from simulation.scenario import load_scenario, true_camera
from vision.camera import PinholeCamera


def test_the_rig_marks_are_two_grids_on_the_planes_of_a_corner():
    p = rig_points(grid=3, spacing_m=0.1)
    assert p.shape == (18, 3)
    # plane (x, z): x = 0.1, 0.2, 0.3, z = -0.1, 0, 0.1 (centred), y = 0; then plane (y, z)
    expect_x = [[a, 0.0, z] for a in (0.1, 0.2, 0.3) for z in (-0.1, 0.0, 0.1)]
    np.testing.assert_allclose(p[:9], expect_x, atol=1e-15)
    np.testing.assert_allclose(p[9:], [[0.0, a, z] for a, _, z in expect_x], atol=1e-15)
    assert rig_points().shape == (72, 3)
    np.testing.assert_allclose(rig_points()[:6, 2], 0.025 * (np.arange(6) - 2.5))


def test_the_rig_stands_ahead_of_the_camera_facing_it():
    X_CR = rig_pose_in_camera(0.7)
    R = X_CR[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)  # right-handed
    np.testing.assert_allclose(X_CR[:3, 3], [0.0, 0.0, 0.7])
    np.testing.assert_allclose(R[:, 2], [0.0, -1.0, 0.0])  # up in the image
    s = np.sqrt(0.5)
    # its x and y axes come back toward the camera at 45 deg on either side of the axis
    assert {tuple(np.round(R[:, i], 12)) for i in (0, 1)} == {
        (round(s, 12), 0.0, round(-s, 12)), (round(-s, 12), 0.0, round(-s, 12))}
    np.testing.assert_allclose(X_CR[3], [0, 0, 0, 1])


def test_the_views_come_from_postures_near_the_goal_with_the_scenarios_defaults(kin):
    s = load_scenario("case_study", ["calibration.poses=3", "calibration.noise_px=0",
                                     "calibration.method=dlt", "seed=5"])
    views = calibration_views(s, kin)
    assert len(views) == 3
    qd = np.asarray(s.task.desired_q)
    spread = np.array([0.05, 0.05, 0.05, 0.10, 0.10, 0.20])  # the documented half-widths
    for v in views:
        assert np.all(np.abs(v.q - qd) <= spread)
        np.testing.assert_allclose(v.X_WC, kin.X_WC(v.q), atol=1e-12)
        # noise 0 (the scenario's): the truth to rounding
        assert v.reprojection_px < 1e-6
        np.testing.assert_allclose(v.p_WC, v.X_WC[:3, 3], atol=1e-8)
        np.testing.assert_allclose(v.R_CW, v.X_WC[:3, :3].T, atol=1e-8)
    # the seed decides the postures: the scenario's seed, or the one given
    again = calibration_views(s, kin, seed=5)
    assert all(np.array_equal(a.q, b.q) for a, b in zip(views, again, strict=True))
    other = calibration_views(s, kin, seed=6)
    assert not np.allclose(views[0].q, other[0].q)
    noisy = calibration_views(s, kin, poses=2, noise_px=1.0)
    assert len(noisy) == 2 and all(0.2 < v.reprojection_px < 3.0 for v in noisy)


def test_the_calibrated_camera_is_the_median_of_the_views():
    def view(fx, fy, cx, cy):
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return View(np.zeros(6), np.eye(4), K, np.eye(3), np.zeros(3), 0.0)

    cam = PinholeCamera(800.0, 800.0, 320.0, 240.0, 1280, 960)
    views = [view(801, 790, 330, 250), view(805, 800, 310, 240), view(799, 812, 320, 235)]
    c = intrinsics_from_views(views, cam)
    assert (c.fx, c.fy, c.cx, c.cy) == (801.0, 800.0, 320.0, 240.0)
    assert (c.width, c.height) == (1280, 960)
    s = load_scenario("case_study")
    assert true_camera(s).width == 640


def test_each_joint_of_a_view_is_drawn_on_its_own(kin):
    s = load_scenario("case_study", ["calibration.poses=4", "calibration.noise_px=0"])
    spread = np.array([0.05, 0.05, 0.05, 0.10, 0.10, 0.20])
    for v in calibration_views(s, kin):
        u = (v.q - np.asarray(s.task.desired_q)) / spread  # U(-1, 1) per joint
        assert np.ptp(u) > 1e-3, u
