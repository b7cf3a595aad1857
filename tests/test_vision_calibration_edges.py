"""Calibration (vision.calibration) at its documented edges, against scipy's RQ
decomposition and projection matrices built by hand from K, R, t."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from vision import calibration as cal
from vision.calibration import (
    decompose_projection_matrix,
    estimate_projection_matrix,
    reprojection_error,
)
from vision.errors import DegenerateGeometryError, VisionError

K0 = np.array([[800.0, 0.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])
R0 = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
T0 = np.array([0.1, -0.2, 3.0])
M0 = K0 @ np.column_stack([R0, T0])


def points(n: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    p = np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 3))
    h = np.column_stack([p, np.ones(n)]) @ M0.T
    return p, h[:, :2] / h[:, 2:]


def test_rq_matches_scipy_up_to_signs() -> None:
    A = np.random.default_rng(1).normal(size=(3, 3))
    Rt, Q = cal._rq(A)
    np.testing.assert_allclose(Rt @ Q, A, atol=1e-12)
    np.testing.assert_allclose(np.tril(Rt, -1), 0.0, atol=1e-14)
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-14)
    Rs, Qs = scipy.linalg.rq(A)
    D = np.diag(np.sign(np.diag(Rt)) * np.sign(np.diag(Rs)))
    np.testing.assert_allclose(Rt @ D, Rs, atol=1e-12)
    np.testing.assert_allclose(D @ Q, Qs, atol=1e-12)


def test_decompose_recovers_K_R_t_with_flipped_axes_and_scale() -> None:
    for scale in (1.0, -3.0, 1e-3):
        K, R, t = decompose_projection_matrix(scale * M0)
        np.testing.assert_allclose(K, K0, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(R, R0, atol=1e-12)
        np.testing.assert_allclose(t, T0, atol=1e-12)
        assert K[2, 2] == 1.0 and np.linalg.det(R) == pytest.approx(1.0)
    with pytest.raises(VisionError, match="M"):
        decompose_projection_matrix(np.eye(3))
    # Rank-2 left block (s3 / s1 = 1e-13 <= 1e-12): not a finite camera.
    with pytest.raises(DegenerateGeometryError, match="singular"):
        decompose_projection_matrix(np.column_stack([np.diag([1.0, 1.0, 1e-13]), np.ones(3)]))
    K, _, _ = decompose_projection_matrix(np.column_stack([np.diag([1.0, 1.0, 1e-11]),
                                                           np.ones(3)]))
    assert np.isfinite(K).all()


@pytest.mark.parametrize("method", ["lsq", "dlt"])
def test_estimate_is_M_scaled_to_unit_m34(method: str) -> None:
    p, uv = points(8)
    M = estimate_projection_matrix(p, uv, method=method)
    np.testing.assert_allclose(M, M0 / M0[2, 3], rtol=1e-8, atol=1e-8)
    assert estimate_projection_matrix(p[:6], uv[:6], method=method).shape == (3, 4)


def test_planarity_tolerance_is_a_parameter() -> None:
    p, uv = points(10)
    p = p.copy()
    p[:, 2] *= 1e-4  # nearly flat: s3 / s1 ~ 1e-4
    s = np.linalg.svd(p - p.mean(0), compute_uv=False)
    ratio = s[2] / s[0]
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        estimate_projection_matrix(p, uv, planarity_tol=1.01 * ratio)
    estimate_projection_matrix(p, uv, planarity_tol=0.99 * ratio)  # no error
    with pytest.raises(DegenerateGeometryError, match="coincide"):
        estimate_projection_matrix(np.ones((7, 3)), uv[:7])


@pytest.mark.parametrize("method", ["lsq", "dlt"])
def test_condition_tolerance_refuses_an_ill_conditioned_system(method: str) -> None:
    p, uv = points(10)
    with pytest.raises(DegenerateGeometryError, match=method):
        estimate_projection_matrix(p, uv, method=method, cond_tol=0.5)
    estimate_projection_matrix(p, uv, method=method, cond_tol=1e-12)


def test_dlt_refuses_coincident_image_points() -> None:
    p, _ = points(8)
    with pytest.raises(DegenerateGeometryError, match="coincide"):
        estimate_projection_matrix(p, np.full((8, 2), 100.0), method="dlt")


def test_reprojection_error_by_hand() -> None:
    p, uv = points(4)
    off = uv + np.array([[3.0, 4.0], [0.0, 0.0], [-1.0, 0.0], [0.0, 2.5]])
    np.testing.assert_allclose(reprojection_error(M0, p, off), [5.0, 0.0, 1.0, 2.5], atol=1e-9)
    with pytest.raises(VisionError, match="M"):
        reprojection_error(M0[:2], p, uv)
    with pytest.raises(VisionError, match="points"):
        reprojection_error(M0, p, uv[:3])


def test_lsq_condition_tolerance_is_the_equilibrated_systems_singular_value_ratio() -> None:
    # The chapter's 2N x 11 system (m34 = 1, Eq. 20) written out, columns scaled to unit
    # norm (which leaves the least-squares solution unchanged); its s_min / s_max is the
    # ratio cond_tol is compared with.
    p, uv = points(10, seed=3)
    rows = []
    for (X, Y, Z), (u, v) in zip(p, uv, strict=True):
        rows.append([X, Y, Z, 1, 0, 0, 0, 0, -u * X, -u * Y, -u * Z])
        rows.append([0, 0, 0, 0, X, Y, Z, 1, -v * X, -v * Y, -v * Z])
    A = np.array(rows)
    s = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    ratio = s[-1] / s[0]
    with pytest.raises(DegenerateGeometryError, match="lsq"):
        estimate_projection_matrix(p, uv, method="lsq", cond_tol=1.001 * ratio)
    estimate_projection_matrix(p, uv, method="lsq", cond_tol=0.999 * ratio)  # no error


def test_dlt_scales_to_unit_m34_whatever_the_points_extent() -> None:
    # World origin 1.2 m in front of the camera, points up to 2 m from it (|m34| = 1.2 |r3|
    # is less than the reference |r3| (1 + max |p|) = 3 |r3|, far from the "m34 ~ 0" case).
    t = np.array([0.1, -0.2, 1.2])
    M = K0 @ np.column_stack([np.eye(3), t])
    p = np.random.default_rng(4).uniform([-2, -2, -0.5], [2, 2, 2], (12, 3))
    h = np.column_stack([p, np.ones(12)]) @ M.T
    got = estimate_projection_matrix(p, h[:, :2] / h[:, 2:], method="dlt")
    np.testing.assert_allclose(got, M / 1.2, rtol=1e-8, atol=1e-8)
    assert np.linalg.det(got[:, :3]) > 0


def test_points_on_an_axis_are_collinear_not_coincident() -> None:
    p = np.column_stack([np.linspace(0, 1, 8), np.zeros(8), np.zeros(8)])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        estimate_projection_matrix(p, np.zeros((8, 2)))


@pytest.mark.parametrize("k", [1e-20, 1.0, 1e20])
def test_reprojection_error_does_not_depend_on_the_scale_of_M(k: float) -> None:
    p, uv = points(6, seed=5)
    off = uv + 0.5
    np.testing.assert_allclose(reprojection_error(k * M0, p, off), np.full(6, np.sqrt(0.5)),
                               rtol=1e-9)


def test_reprojection_error_names_the_point_on_the_principal_plane_and_checks_shapes() -> None:
    p, uv = points(3, seed=6)
    C = -R0.T @ T0  # camera centre in W
    q = p.copy()
    q[1] = C + R0[0]  # beside the centre, along the camera's x axis: on the principal plane
    with pytest.raises(DegenerateGeometryError, match=r"p_WP\[1\]"):
        reprojection_error(M0, q, uv)
    for bad_p, bad_uv in ((np.zeros(3), np.zeros((3, 2))), (np.zeros((1, 4, 3)), np.zeros((1, 2))),
                          (np.zeros((4, 4)), np.zeros((4, 2)))):
        with pytest.raises(VisionError, match="p_WP"):
            reprojection_error(M0, bad_p, bad_uv)
    with pytest.raises(VisionError, match=r"\bM\b"):
        reprojection_error(np.full((3, 4), np.nan), p, uv)


def test_correspondence_shapes_are_checked_for_both_arrays() -> None:
    p, uv = points(6, seed=7)
    for bad_uv in (np.zeros(6), np.zeros((1, 6, 2)), np.zeros((6, 3))):
        with pytest.raises(VisionError, match="uv"):
            reprojection_error(M0, p, bad_uv)
        with pytest.raises(VisionError, match="uv"):
            estimate_projection_matrix(p, bad_uv)
    # Shapes whose point counts happen to agree: still refused.
    with pytest.raises(VisionError, match="uv"):
        reprojection_error(M0, p[:2], np.zeros(2))
    with pytest.raises(VisionError, match="uv"):
        reprojection_error(M0, p[:1], np.zeros((1, 1, 2)))
    for bad_p in (np.zeros((1, 6, 3)), np.zeros((6, 4))):
        with pytest.raises(VisionError, match="p_WP"):
            estimate_projection_matrix(bad_p, uv)
    with pytest.raises(VisionError, match=r"\bM\b"):
        decompose_projection_matrix(np.full((3, 4), np.nan))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_dlt_recovers_a_distant_wide_scene(seed: int) -> None:
    # Points spread +-20 m at 80 m (a few hundred px): M[2, 3] = 1 and det(M[:, :3]) > 0
    # whatever the scale of the DLT's null vector.
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
    M = K0 @ np.column_stack([R, [0.5, -0.3, 80.0]])
    p = rng.uniform(-20, 20, (12, 3))
    h = np.column_stack([p, np.ones(12)]) @ M.T
    got = estimate_projection_matrix(p, h[:, :2] / h[:, 2:], method="dlt")
    np.testing.assert_allclose(got, M / 80.0, rtol=1e-7, atol=1e-9)
    assert np.linalg.det(got[:, :3]) > 0


def test_principal_plane_test_is_per_point_relative_to_its_own_homogeneous_image():
    """M = [I | 0]: h = p. A point with w = 3e-12 |h| is off the plane (its pixel is finite,
    by hand 1/3e-12), even beside a point 1e4 times farther out; at w = 0.5e-12 |h| it is
    refused, naming it."""
    M = np.hstack([np.eye(3), np.zeros((3, 1))])
    p = np.array([[1.0, 0.0, 3e-12], [1e4, 0.0, 1.0]])
    uv = np.array([[0.0, 0.0], [1e4, 0.0]])
    err = reprojection_error(M, p, uv)
    np.testing.assert_allclose(err, [1.0 / 3e-12, 0.0], rtol=1e-12)
    p[0, 2] = 0.5e-12
    with pytest.raises(DegenerateGeometryError, match=r"p_WP\[0\]"):
        reprojection_error(M, p, uv)
