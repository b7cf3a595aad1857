"""Tests of the epipolar geometry: F/E from poses, normalized 8-point estimation (against
OpenCV's FM_8POINT), epipoles, lines, distances, parametric lines and E decomposition."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_vision_scenes import SETTINGS, Scene, look_at, make_scene, scenes

from vision import (
    DegenerateGeometryError,
    InsufficientPointsError,
    NonFiniteInputError,
    PinholeCamera,
    VisionError,
    decompose_essential,
    epipolar_line_direction,
    epipolar_lines,
    epipolar_lines_in_first,
    epipoles,
    essential_from_poses,
    estimate_fundamental,
    estimate_fundamental_batch,
    fundamental_from_poses,
    fundamental_to_normalized,
    invert_pose,
    make_pose,
    parametric_epipolar_line,
    relative_pose_from_essential,
    rotation_from_axis_angle,
    sampson_distance,
    skew,
    symmetric_epipolar_distance,
    transform_points,
)


def h(uv: np.ndarray) -> np.ndarray:
    return np.column_stack([uv, np.ones(len(uv))])


def true_F(scene: Scene) -> np.ndarray:
    return fundamental_from_poses(scene.cam1.K, scene.cam2.K, scene.X_WC1, scene.X_WC2)


def same_up_to_sign(A: np.ndarray, B: np.ndarray) -> float:
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.linalg.norm(A - B), np.linalg.norm(A + B))


def default_scene(n: int = 30, seed: int = 0) -> Scene:
    cam = PinholeCamera(800, 780, 330, 250, 640, 480)
    return make_scene(np.random.default_rng(seed), cam, cam, n)


# --- F and E from poses -------------------------------------------------------------------


@SETTINGS
@given(scenes())
def test_F_from_poses_satisfies_epipolar_constraint(scene: Scene) -> None:
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    F = true_F(scene)
    assert np.linalg.norm(F) == pytest.approx(1.0)
    x1, x2 = h(uv1), h(uv2)
    r = np.einsum("ni,ij,nj->n", x2, F, x1)
    rel = np.abs(r) / (np.linalg.norm(x2, axis=1) * np.linalg.norm(x1 @ F.T, axis=1))
    assert np.all(rel < 1e-9)
    assert np.linalg.matrix_rank(F, tol=1e-10) == 2
    # E in normalized coordinates, and F = K2^-T E K1^-1 up to scale.
    E = essential_from_poses(scene.X_WC1, scene.X_WC2)
    x1n = h(scene.cam1.to_normalized(uv1))
    x2n = h(scene.cam2.to_normalized(uv2))
    assert np.max(np.abs(np.einsum("ni,ij,nj->n", x2n, E, x1n))) < 1e-9
    assert same_up_to_sign(fundamental_to_normalized(F, scene.cam1.K, scene.cam2.K), E) < 1e-9


def test_F_from_poses_matches_eq25_by_hand() -> None:
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    X_WC1 = np.eye(4)
    X_WC2 = make_pose(np.eye(3), [1.0, 0.0, 0.0])  # camera 2 one metre to the right
    # X_C2C1: p_C2 = p_C1 - (1, 0, 0); F = K^-T [t]x K^-1 with t = (-1, 0, 0).
    F = fundamental_from_poses(K, K, X_WC1, X_WC2)
    Ki = np.linalg.inv(K)
    F_hand = Ki.T @ skew(np.array([-1.0, 0, 0])) @ Ki
    np.testing.assert_allclose(F, F_hand / np.linalg.norm(F_hand), atol=1e-15)
    with pytest.raises(DegenerateGeometryError, match="zero baseline"):
        fundamental_from_poses(K, K, X_WC1, X_WC1)
    with pytest.raises(DegenerateGeometryError, match="zero baseline"):
        essential_from_poses(X_WC1, make_pose(rotation_from_axis_angle([0, 0.3, 0]), np.zeros(3)))


# --- estimation ---------------------------------------------------------------------------


@SETTINGS
@given(scenes())
def test_estimate_equals_F_from_poses_on_noiseless_data(scene: Scene) -> None:
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    est = estimate_fundamental(uv1, uv2)
    assert not est.degenerate and est.reason == ""
    assert est.F.shape == (3, 3) and np.linalg.norm(est.F) == pytest.approx(1.0)
    assert same_up_to_sign(est.F, true_F(scene)) < 1e-6
    s = np.linalg.svd(est.F, compute_uv=False)
    assert s[2] < 1e-12 * s[0]  # rank 2
    assert est.singular_values.shape == (9,) and np.all(np.diff(est.singular_values) <= 0)
    assert 0.0 <= est.degeneracy < 1e-3
    assert est.residual < 1e-6
    flat = est.F.ravel()
    assert flat[np.argmax(np.abs(flat))] > 0  # deterministic sign


def hartley_8_point(uv1: np.ndarray, uv2: np.ndarray) -> tuple[np.ndarray, float]:
    """The normalized 8-point algorithm written out from Hartley & Zisserman (Alg. 11.1),
    sharing nothing with vision/: F (unit norm, largest entry positive) with uv2^T F uv1 = 0,
    and the degeneracy min(1, max(s9, 1e-6 s1) / s8) of the normalized design matrix."""
    def T_of(uv):
        c = uv.mean(axis=0)
        s = np.sqrt(2) / np.mean(np.hypot(*(uv - c).T))
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    T1, T2 = T_of(uv1), T_of(uv2)
    x1 = h(uv1) @ T1.T
    x2 = h(uv2) @ T2.T
    A = np.array([np.kron(b, a) for a, b in zip(x1, x2, strict=True)])  # x2_i x1_j, row-major
    _, sv, Vt = np.linalg.svd(A)
    sv = np.r_[sv, np.zeros(9 - len(sv))]
    U, S, Vt2 = np.linalg.svd(Vt[-1].reshape(3, 3))
    F = T2.T @ (U @ np.diag([S[0], S[1], 0.0]) @ Vt2) @ T1
    F = F / np.linalg.norm(F)
    F = F * np.sign(F.flat[np.argmax(np.abs(F))])
    return F, min(1.0, max(sv[8], 1e-6 * sv[0]) / sv[7])


@SETTINGS
@given(scenes(), st.integers(0, 2**32 - 1))
def test_batch_matches_an_independent_8_point_and_the_single_estimate(
        scene: Scene, seed: int) -> None:
    rng = np.random.default_rng(seed)
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    n1 = uv1 + rng.normal(0, 0.5, (3,) + uv1.shape)
    n2 = uv2 + rng.normal(0, 0.5, (3,) + uv2.shape)
    F, deg, flag = estimate_fundamental_batch(n1, n2)
    assert F.shape == (3, 3, 3) and deg.shape == (3,) and flag.dtype == bool
    for b in range(3):
        F_ref, deg_ref = hartley_8_point(n1[b], n2[b])
        # The same algorithm in double precision: the two agree to rounding times the
        # conditioning of the null vector (1 / (s8 - s9) of the normalized design matrix);
        # over 200 seeded scenes the largest difference is 4e-11; hypothesis's scenes reach
        # 1.8e-9 (fx = 300 px with a 0.8 aspect: a worse-conditioned design). Bound 1e-8.
        assert np.linalg.norm(F[b] - F_ref) < 1e-8
        assert deg[b] == pytest.approx(deg_ref, rel=1e-3, abs=1e-6)
        assert flag[b] == (deg_ref > 0.5)
        est = estimate_fundamental(n1[b], n2[b], raise_on_degenerate=False)
        assert np.linalg.norm(F[b] - est.F) < 1e-8 and flag[b] == est.degenerate


@SETTINGS
@given(scenes(n_min=8, n_max=40), st.integers(0, 2**32 - 1))
def test_agrees_with_opencv_on_noisy_data(scene: Scene, seed: int) -> None:
    rng = np.random.default_rng(seed)
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    # OpenCV works on float32 points: give both the same (float32-representable) input.
    n1 = (uv1 + rng.normal(0, 0.5, uv1.shape)).astype(np.float32).astype(np.float64)
    n2 = (uv2 + rng.normal(0, 0.5, uv2.shape)).astype(np.float32).astype(np.float64)
    est = estimate_fundamental(n1, n2, raise_on_degenerate=False)
    F_cv, _ = cv2.findFundamentalMat(n1, n2, cv2.FM_8POINT)
    assert F_cv is not None and F_cv.shape == (3, 3)
    d_ours = np.median(symmetric_epipolar_distance(est.F, n1, n2))
    d_cv = np.median(symmetric_epipolar_distance(F_cv, n1, n2))
    assert d_ours <= 1.01 * d_cv + 1e-9
    assert d_cv <= 1.01 * d_ours + 1e-9
    if est.degeneracy < 0.1:  # well-conditioned: the same algorithm gives the same F
        assert same_up_to_sign(est.F, F_cv) < 1e-5


def test_errors_and_degenerate_cases() -> None:
    scene = default_scene()
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    with pytest.raises(InsufficientPointsError, match="8"):
        estimate_fundamental(uv1[:7], uv2[:7])
    with pytest.raises(InsufficientPointsError, match="8"):
        estimate_fundamental_batch(uv1[None, :7], uv2[None, :7])
    bad = uv1.copy()
    bad[2, 0] = np.nan
    with pytest.raises(NonFiniteInputError, match="uv1"):
        estimate_fundamental(bad, uv2)
    with pytest.raises(NonFiniteInputError, match="uv2"):
        estimate_fundamental_batch(uv1[None], np.where(uv2 > 300, np.inf, uv2)[None])
    with pytest.raises(VisionError, match="same shape"):
        estimate_fundamental(uv1, uv2[:20])
    # Identical views (zero baseline).
    with pytest.raises(DegenerateGeometryError, match="identical views"):
        estimate_fundamental(uv1, uv1)
    est = estimate_fundamental(uv1, uv1, raise_on_degenerate=False)
    assert est.degenerate and "identical" in est.reason and np.all(np.isfinite(est.F))
    assert est.degeneracy > 0.99
    # Pure rotation (zero baseline, different images): a homography.
    X_rot = scene.X_WC1 @ make_pose(rotation_from_axis_angle([0.05, -0.1, 0.02]), np.zeros(3))
    uv_rot, _ = scene.cam1.project(transform_points(invert_pose(X_rot), scene.p_WP))
    with pytest.raises(DegenerateGeometryError, match="homography"):
        estimate_fundamental(uv1, uv_rot)
    # Coplanar points.
    planar = scene.p_WP.copy()
    planar[:, 2] = 0.3 * planar[:, 0] - 0.1 * planar[:, 1]
    flat = Scene(scene.cam1, scene.cam2, scene.X_WC1, scene.X_WC2, planar)
    p1, _ = flat.image(1)
    p2, _ = flat.image(2)
    with pytest.raises(DegenerateGeometryError, match="coplanar"):
        estimate_fundamental(p1, p2)
    est = estimate_fundamental(p1, p2, raise_on_degenerate=False)
    assert est.degenerate and "coplanar" in est.reason and np.all(np.isfinite(est.F))
    # Duplicates leaving fewer than 8 distinct correspondences.
    d1, d2 = uv1[:8].copy(), uv2[:8].copy()
    d1[7], d2[7] = d1[3] + 1e-9, d2[3]
    with pytest.raises(DegenerateGeometryError, match="distinct"):
        estimate_fundamental(d1, d2)
    # One duplicate among many points is harmless.
    assert not estimate_fundamental(np.vstack([uv1, uv1[:1]]), np.vstack([uv2, uv2[:1]])).degenerate
    # All points coincide: no F can be formed -> zeros, flagged.
    same = np.tile(uv1[:1], (10, 1))
    est = estimate_fundamental(same, uv2[:10], raise_on_degenerate=False)
    assert est.degenerate and not np.any(est.F) and "coincide" in est.reason
    with pytest.raises(DegenerateGeometryError, match="coincide"):
        estimate_fundamental(same, uv2[:10])
    # Batch: flags instead of raising, never NaN.
    F, deg, flag = estimate_fundamental_batch(
        np.stack([uv1, uv1, p1, np.tile(uv1[:1], (30, 1))]), np.stack([uv2, uv1, p2, uv2])
    )
    np.testing.assert_array_equal(flag, [False, True, True, True])
    assert np.all(np.isfinite(F)) and np.all(np.isfinite(deg)) and not np.any(F[3])
    assert np.all((deg >= 0) & (deg <= 1))


# --- epipoles and lines -------------------------------------------------------------------


@SETTINGS
@given(scenes())
def test_epipoles_are_null_vectors_and_images_of_the_other_centre(scene: Scene) -> None:
    F = true_F(scene)
    ep = epipoles(F)
    assert np.linalg.norm(F @ ep.e1) < 1e-12 and np.linalg.norm(F.T @ ep.e2) < 1e-12
    assert np.linalg.norm(ep.e1) == pytest.approx(1.0)
    # e1 = image of camera 2's centre in view 1 (homogeneous, any sign of depth).
    c2_in_1 = transform_points(invert_pose(scene.X_WC1), scene.X_WC2[:3, 3])
    c1_in_2 = transform_points(invert_pose(scene.X_WC2), scene.X_WC1[:3, 3])
    assert same_up_to_sign(scene.cam1.K @ c2_in_1, ep.e1) < 1e-9
    assert same_up_to_sign(scene.cam2.K @ c1_in_2, ep.e2) < 1e-9
    if not ep.e1_at_infinity:
        x = scene.cam1.K @ c2_in_1
        np.testing.assert_allclose(ep.e1_px(), x[:2] / x[2], rtol=1e-7)
    # Every epipolar line in image 2 passes through e2, and contains the matching point.
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    l2 = epipolar_lines(F, uv1)
    np.testing.assert_allclose(np.hypot(l2[:, 0], l2[:, 1]), 1.0)
    assert np.all(np.abs(np.einsum("ni,ni->n", h(uv2), l2)) < 1e-6)
    assert np.all(np.abs(l2 @ ep.e2) < 1e-9 * np.linalg.norm(l2, axis=1))
    l1 = epipolar_lines_in_first(F, uv2)
    assert np.all(np.abs(np.einsum("ni,ni->n", h(uv1), l1)) < 1e-6)
    assert np.all(sampson_distance(F, uv1, uv2) < 1e-6)
    assert np.all(symmetric_epipolar_distance(F, uv1, uv2) < 1e-6)


def test_epipole_at_infinity() -> None:
    cam = PinholeCamera(500, 500, 320, 240, 640, 480)
    X1 = np.eye(4)
    X2 = make_pose(np.eye(3), [0.5, 0.0, 0.0])  # sideways: both epipoles at infinity
    ep = epipoles(fundamental_from_poses(cam.K, cam.K, X1, X2))
    assert ep.e1_at_infinity and ep.e2_at_infinity
    np.testing.assert_allclose(np.abs(ep.e2), [1, 0, 0], atol=1e-12)
    with pytest.raises(DegenerateGeometryError, match="infinity"):
        ep.e2_px()
    with pytest.raises(DegenerateGeometryError, match="rank"):
        epipoles(np.diag([1.0, 0.0, 0.0]))


def test_sampson_and_symmetric_distance_by_hand() -> None:
    # Pure x-translation in normalized coordinates: x2^T F x1 = y1 - y2.
    F = np.array([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    uv1 = np.array([[0.0, 0.0], [3.0, 2.0]])
    uv2 = np.array([[0.0, 1.0], [-1.0, 2.0]])
    # r = y1 - y2, ||(F x1)_12||^2 = ||(F^T x2)_12||^2 = 1 -> Sampson = |r| / sqrt(2).
    np.testing.assert_allclose(sampson_distance(F, uv1, uv2), [1 / np.sqrt(2), 0.0])
    # Both point-to-line distances are |y1 - y2| -> RMS = |r|.
    np.testing.assert_allclose(symmetric_epipolar_distance(F, uv1, uv2), [1.0, 0.0])
    # A generic F, against the formula written out.
    G = np.array([[1e-6, -2e-5, 3e-3], [1.5e-5, 2e-6, -4e-3], [-2e-3, 5e-3, 1.0]])
    a, b = np.array([[100.0, 200.0]]), np.array([[110.0, 190.0]])
    x1, x2 = np.array([100.0, 200, 1]), np.array([110.0, 190, 1])
    Gx1, Gtx2 = G @ x1, G.T @ x2
    expect = abs(x2 @ G @ x1) / np.sqrt(Gx1[0] ** 2 + Gx1[1] ** 2 + Gtx2[0] ** 2 + Gtx2[1] ** 2)
    np.testing.assert_allclose(sampson_distance(G, a, b), [expect], rtol=1e-12)
    with pytest.raises(DegenerateGeometryError, match="epipole"):
        epipolar_lines(skew(np.array([0.0, 0.0, 1.0])), np.zeros((1, 2)))  # x1 = e1: F x1 = 0
    with pytest.raises(DegenerateGeometryError, match="Sampson"):
        sampson_distance(skew(np.array([0.0, 0.0, 1.0])), np.zeros((1, 2)), np.zeros((1, 2)))


# --- parametric epipolar line (Eq. 26-29) ------------------------------------------------


@SETTINGS
@given(scenes())
def test_parametric_line_lies_on_epipolar_line_and_hits_the_match(scene: Scene) -> None:
    P1 = scene.cam1.projection_matrix(scene.X_WC1)
    P2 = scene.cam2.projection_matrix(scene.X_WC2)
    C1 = scene.X_WC1[:3, 3]
    uv1, Z1 = scene.image(1)
    uv2, _ = scene.image(2)
    F = true_F(scene)
    lam = np.array([0.5, 1.0, 2.0, 7.0])
    m2 = parametric_epipolar_line(P1, P2, C1, uv1[:, None, :], lam[None, :])
    assert m2.shape == (len(uv1), 4, 2)
    l2 = epipolar_lines(F, uv1)
    dist = np.einsum("nki,ni->nk", np.concatenate([m2, np.ones(m2.shape[:-1] + (1,))], -1), l2)
    assert np.max(np.abs(dist)) < 1e-6 * (1 + np.max(np.abs(m2)))
    # lam = depth of the point in camera 1 gives its image in view 2.
    np.testing.assert_allclose(parametric_epipolar_line(P1, P2, C1, uv1, Z1), uv2, atol=1e-6)
    # Eq. 28-29 against a central difference, and the unit direction along the line.
    d = epipolar_line_direction(P1, P2, C1, uv1, Z1)
    eps = 1e-6 * Z1
    fd = (
        parametric_epipolar_line(P1, P2, C1, uv1, Z1 + eps)
        - parametric_epipolar_line(P1, P2, C1, uv1, Z1 - eps)
    ) / (2 * eps[:, None])
    np.testing.assert_allclose(d, fd, rtol=1e-4, atol=1e-6 * np.max(np.abs(fd)))
    u = epipolar_line_direction(P1, P2, C1, uv1, Z1, unit=True)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)
    assert np.all(np.abs(np.einsum("ni,ni->n", u, l2[:, :2])) < 1e-9)
    if not epipoles(F).e2_at_infinity:
        np.testing.assert_allclose(
            parametric_epipolar_line(P1, P2, C1, uv1[0], 0.0), epipoles(F).e2_px(), rtol=1e-9
        )


def test_parametric_line_with_epipole_at_infinity() -> None:
    cam = PinholeCamera(500, 500, 320, 240, 640, 480)
    X1 = np.eye(4)
    X2 = make_pose(rotation_from_axis_angle([0.0, 0.0, 0.3]), [0.4, 0.3, 0.0])  # C1 in plane 2
    P1, P2 = cam.projection_matrix(X1), cam.projection_matrix(X2)
    ep = epipoles(fundamental_from_poses(cam.K, cam.K, X1, X2))
    assert ep.e2_at_infinity
    m1 = np.array([[100.0, 50.0], [400.0, 300.0], [320.0, 240.0]])
    u = epipolar_line_direction(P1, P2, np.zeros(3), m1, 0.0, unit=True)
    e = ep.e2[:2] / np.linalg.norm(ep.e2[:2])
    np.testing.assert_allclose(np.abs(u @ e), 1.0, atol=1e-12)  # parallel to (e_1, e_2)
    with pytest.raises(DegenerateGeometryError, match="infinity"):
        parametric_epipolar_line(P1, P2, np.zeros(3), m1, 0.0)
    with pytest.raises(DegenerateGeometryError, match="unit=True"):
        epipolar_line_direction(P1, P2, np.zeros(3), m1, 0.0)
    d = epipolar_line_direction(P1, P2, np.zeros(3), m1, 2.0)  # finite away from lam = 0
    np.testing.assert_allclose(np.abs(d / np.linalg.norm(d, axis=1, keepdims=True) @ e), 1.0)
    with pytest.raises(VisionError, match="C1"):
        parametric_epipolar_line(P1, P2, np.ones(3), m1, 1.0)


# --- essential decomposition --------------------------------------------------------------


@SETTINGS
@given(scenes())
def test_relative_pose_from_essential_picks_the_true_pose(scene: Scene) -> None:
    E = essential_from_poses(scene.X_WC1, scene.X_WC2)
    X_C2C1 = invert_pose(scene.X_WC2) @ scene.X_WC1
    R_true, t_true = X_C2C1[:3, :3], X_C2C1[:3, 3] / np.linalg.norm(X_C2C1[:3, 3])
    cands = decompose_essential(E)
    assert len(cands) == 4
    for R, t in cands:
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        assert same_up_to_sign(skew(t) @ R, E) < 1e-9
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    x1n, x2n = scene.cam1.to_normalized(uv1), scene.cam2.to_normalized(uv2)
    R, t, n_front = relative_pose_from_essential(E, x1n, x2n)
    np.testing.assert_allclose(R, R_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    assert n_front == len(uv1)


def test_twisted_pair_is_the_spurious_180_degree_equilibrium() -> None:
    """R' = rot(pi about the baseline) R gives the same E up to sign but fails cheirality."""
    scene = default_scene()
    X_C2C1 = invert_pose(scene.X_WC2) @ scene.X_WC1
    R, t = X_C2C1[:3, :3], X_C2C1[:3, 3]
    R_twist = rotation_from_axis_angle(np.pi * t / np.linalg.norm(t)) @ R
    E, E_twist = skew(t) @ R, skew(t) @ R_twist
    assert same_up_to_sign(E, E_twist) < 1e-12
    uv1, _ = scene.image(1)
    uv2, _ = scene.image(2)
    x1n, x2n = scene.cam1.to_normalized(uv1), scene.cam2.to_normalized(uv2)
    R_est, _, n = relative_pose_from_essential(E_twist, x1n, x2n)
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    assert n == len(uv1)
    with pytest.raises(DegenerateGeometryError, match="rank"):
        decompose_essential(np.zeros((3, 3)))


def test_camera_pointing_checks_for_look_at_helper() -> None:
    X = look_at(np.array([0.0, 0.0, -3.0]), np.zeros(3), np.array([0.0, -1.0, 0.0]), 0.0)
    np.testing.assert_allclose(X[:3, 2], [0, 0, 1], atol=1e-12)  # optical axis toward target
