"""Tests of vision/calibration.py: projection-matrix estimation (chapter lsq and DLT),
RQ decomposition and reprojection error."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_vision_scenes import SETTINGS, scenes

from vision import (
    DegenerateGeometryError,
    InsufficientPointsError,
    NonFiniteInputError,
    VisionError,
    decompose_projection_matrix,
    estimate_projection_matrix,
    invert_pose,
    reprojection_error,
)


def _true(scene):
    X_CW = invert_pose(scene.X_WC1)
    return scene.cam1.K, X_CW[:3, :3], X_CW[:3, 3]


@SETTINGS
@given(scenes(n_min=6, n_max=30), st.sampled_from(["lsq", "dlt"]))
def test_recovers_K_R_t_on_noiseless_data(scene, method: str) -> None:
    uv, _ = scene.image(1)
    M = estimate_projection_matrix(scene.p_WP, uv, method=method)
    assert M.shape == (3, 4)
    K_true, R_true, t_true = _true(scene)
    # The world origin (target) is in front of the camera here, so M[2, 3] = 1 both ways.
    assert M[2, 3] == pytest.approx(1.0)
    K, R, t = decompose_projection_matrix(M)
    np.testing.assert_allclose(K, K_true, rtol=1e-6, atol=1e-5 * K_true[0, 0])
    np.testing.assert_allclose(R, R_true, atol=1e-7)
    np.testing.assert_allclose(t, t_true, atol=1e-6)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.all(reprojection_error(M, scene.p_WP, uv) < 1e-6)


@SETTINGS
@given(scenes(n_min=20, n_max=40))
def test_lsq_and_dlt_agree_and_fit_noisy_data(scene) -> None:
    uv, _ = scene.image(1)
    rng = np.random.default_rng(0)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    n = len(uv)
    # Least squares of 2N pixel residuals (sigma = 0.5 px each) with 11 parameters: the RMS
    # point distance is sigma sqrt(2 (1 - 11 / 2N)), 0.60-0.66 px for N = 20-40; its
    # sampling spread (chi-square, >= 29 dof) is ~13 %, so [0.7, 1.3] x that is ~2.3 sigma.
    expected_rms = 0.5 * np.sqrt(2.0 * (1.0 - 11.0 / (2 * n)))
    Ks, pixels = {}, {}
    for method in ("lsq", "dlt"):
        M = estimate_projection_matrix(scene.p_WP, noisy, method=method)
        err = reprojection_error(M, scene.p_WP, noisy)
        assert 0.7 * expected_rms < np.sqrt(np.mean(err**2)) < 1.3 * expected_rms
        K, _, _ = decompose_projection_matrix(M)
        assert K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == pytest.approx(1.0)
        ph = np.column_stack([scene.p_WP, np.ones(n)]) @ M.T
        Ks[method], pixels[method] = K, ph[:, :2] / ph[:, 2:]
    # lsq (m34 = 1, unnormalized) and DLT (Hartley-normalized SVD) minimize different
    # algebraic errors of the same data: over 300 seeded scenes their predicted pixels differ
    # by <= 0.022 px RMS and their fx by <= 1.5 %. Bounds: 0.1 px, 3 % (a wrong method, e.g.
    # a dropped row or an unnormalized DLT at these scales, is off by pixels).
    d = np.sqrt(np.mean(np.sum((pixels["lsq"] - pixels["dlt"]) ** 2, axis=1)))
    assert d < 0.1
    np.testing.assert_allclose(Ks["lsq"][[0, 1], [0, 1]], Ks["dlt"][[0, 1], [0, 1]], rtol=0.03)


def test_decompose_handles_negative_scale_and_skewless_K() -> None:
    K = np.array([[800.0, 0, 320], [0, 780, 250], [0, 0, 1]])
    th = 0.4
    R = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    t = np.array([0.1, -0.2, 3.0])
    M = -2.5 * K @ np.column_stack([R, t])
    K2, R2, t2 = decompose_projection_matrix(M)
    np.testing.assert_allclose(K2, K, atol=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def test_dlt_sign_gives_positive_depth_when_origin_behind_camera() -> None:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    t = np.array([0.0, 0.0, -1.0])  # world origin 1 m behind the camera
    rng = np.random.default_rng(5)
    p = rng.uniform([-1, -1, 3], [1, 1, 5], (12, 3))  # points at depth 2..4 m
    h = (p + t) @ K.T
    uv = h[:, :2] / h[:, 2:]
    M = estimate_projection_matrix(p, uv, method="dlt")
    assert M[2, 3] == pytest.approx(-1.0)
    depth = np.column_stack([p, np.ones(12)]) @ M[2] * np.sign(np.linalg.det(M[:, :3]))
    assert np.all(depth > 0)
    _, _, t2 = decompose_projection_matrix(M)
    np.testing.assert_allclose(t2, t, atol=1e-9)


def test_errors() -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform(-1, 1, (10, 3)) + [0, 0, 5]
    uv = p[:, :2] / p[:, 2:] * 500 + 320  # camera centre at the world origin
    with pytest.raises(DegenerateGeometryError, match="principal plane"):
        estimate_projection_matrix(p, uv, method="lsq")  # m34 = 0 cannot be scaled to 1
    M0 = estimate_projection_matrix(p, uv, method="dlt")
    assert np.all(reprojection_error(M0, p, uv) < 1e-8)
    uv = (p[:, :2] + 0.2) / (p[:, 2:] - 2.0) * 500 + 320  # world origin 2 m behind the camera
    with pytest.raises(InsufficientPointsError, match="6"):
        estimate_projection_matrix(p[:5], uv[:5])
    planar = p.copy()
    planar[:, 2] = 5.0 + 0.3 * planar[:, 0] - 0.2 * planar[:, 1]
    for method in ("lsq", "dlt"):
        with pytest.raises(DegenerateGeometryError, match="coplanar"):
            estimate_projection_matrix(planar, uv, method=method)
    collinear = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError, match="coplanar or collinear"):
        estimate_projection_matrix(collinear, uv)
    bad = uv.copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteInputError, match="uv"):
        estimate_projection_matrix(p, bad)
    with pytest.raises(NonFiniteInputError, match="p_WP"):
        estimate_projection_matrix(np.where(p > 0.9, np.inf, p), uv)
    with pytest.raises(VisionError, match="method"):
        estimate_projection_matrix(p, uv, method="svd")
    with pytest.raises(VisionError, match="points"):
        estimate_projection_matrix(p, uv[:8])
    with pytest.raises(DegenerateGeometryError, match="singular"):
        decompose_projection_matrix(np.zeros((3, 4)))
    M = estimate_projection_matrix(p, uv)
    C = np.linalg.svd(M)[2][-1]
    on_plane = np.array([[C[0] / C[3] + 1.0, C[1] / C[3], C[2] / C[3]]])  # beside the centre
    with pytest.raises(DegenerateGeometryError, match="principal plane"):
        reprojection_error(M, on_plane, np.zeros((1, 2)))
