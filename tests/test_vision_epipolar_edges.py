"""Epipolar geometry (vision.epipolar, vision.epipolar_distances, vision.essential) on
hand-built poses, at the edges of the documented tolerances, with expected values written
out by hand or from an independent formula (finite differences, numpy SVD)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision.epipolar import (
    Epipoles,
    epipolar_line_direction,
    epipoles,
    essential_from_poses,
    fundamental_from_poses,
    fundamental_to_normalized,
    parametric_epipolar_line,
)
from vision.epipolar_distances import (
    check_fundamental,
    epipolar_lines,
    epipolar_lines_in_first,
    sampson_distance,
    sampson_residual,
    symmetric_epipolar_distance,
)
from vision.errors import DegenerateGeometryError, VisionError
from vision.essential import _depths, decompose_essential, relative_pose_from_essential
from vision.transforms import make_pose, rotation_from_rpy

K = np.array([[500.0, 0.0, 320.0], [0.0, 450.0, 240.0], [0.0, 0.0, 1.0]])
I4 = np.eye(4)


def translation(t) -> np.ndarray:
    return make_pose(np.eye(3), np.asarray(t, float))


# ----------------------------------------------------------------------------- from poses
def test_essential_of_a_pure_sideways_translation_by_hand() -> None:
    # Camera 2 at x = 1 in W, camera 1 at the origin: p_C2 = p_C1 - (1, 0, 0), t = (-1, 0, 0),
    # E = [t]x = [[0, 0, 0], [0, 0, 1], [0, -1, 0]], / sqrt(2).
    E = essential_from_poses(I4, translation([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(E, np.array([[0, 0, 0], [0, 0, 1], [0, -1, 0]]) / math.sqrt(2),
                               atol=1e-15)
    F = fundamental_from_poses(K, K, I4, translation([1.0, 0.0, 0.0]))
    Ki = np.linalg.inv(K)
    ref = Ki.T @ np.array([[0, 0, 0], [0, 0, 1], [0, -1, 0.0]]) @ Ki
    np.testing.assert_allclose(F, ref / np.linalg.norm(ref), atol=1e-15)
    # Horizontal epipolar lines: a point and any point on the same row satisfy x2^T F x1 = 0.
    x1, x2 = np.array([100.0, 200.0, 1.0]), np.array([420.0, 200.0, 1.0])
    assert x2 @ F @ x1 == pytest.approx(0.0, abs=1e-15)
    assert abs(np.array([420.0, 201.0, 1.0]) @ F @ x1) > 1e-6


def test_fundamental_with_two_different_intrinsics_fits_projected_points() -> None:
    K2 = np.array([[700.0, 0.0, 300.0], [0.0, 710.0, 260.0], [0.0, 0.0, 1.0]])
    X1 = make_pose(rotation_from_rpy([0.1, -0.05, 0.2]), [0.0, 0.1, -2.0])
    X2 = make_pose(rotation_from_rpy([-0.1, 0.3, 0.0]), [0.5, 0.0, -1.8])
    F = fundamental_from_poses(K, K2, X1, X2)
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.3, 0.3, (6, 3))

    def image(Kc, X):
        Xi = np.linalg.inv(X)
        pc = P @ Xi[:3, :3].T + Xi[:3, 3]
        h = pc @ Kc.T
        return h / h[:, 2:]

    x1, x2 = image(K, X1), image(K2, X2)
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", x2, F, x1), 0.0, atol=1e-12)
    assert np.linalg.norm(F) == pytest.approx(1.0)
    # In normalized coordinates: Fn = K2^T F K1.
    Fn = fundamental_to_normalized(F, K, K2)
    n1, n2 = x1 @ np.linalg.inv(K).T, x2 @ np.linalg.inv(K2).T
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", n2, Fn, n1), 0.0, atol=1e-12)
    np.testing.assert_allclose(Fn, K2.T @ F @ K, rtol=1e-12)


def test_baseline_tolerance_is_inclusive() -> None:
    X2 = translation([0.25, 0.0, 0.0])  # |t| = 0.25 exactly
    with pytest.raises(DegenerateGeometryError):
        essential_from_poses(I4, X2, baseline_tol=0.25)
    assert essential_from_poses(I4, X2, baseline_tol=0.2499).shape == (3, 3)
    with pytest.raises(DegenerateGeometryError):
        fundamental_from_poses(K, K, I4, I4)
    with pytest.raises(VisionError):
        essential_from_poses(np.stack([I4, I4]), np.stack([X2, X2]))


def test_singular_intrinsics_are_refused() -> None:
    Ks = np.diag([1.0, 1.0, 1e-13])  # s3 / s1 = 1e-13 <= 1e-12
    with pytest.raises(VisionError, match="K1"):
        fundamental_from_poses(Ks, K, I4, translation([1, 0, 0]))
    with pytest.raises(VisionError, match="K2"):
        fundamental_from_poses(K, np.eye(4), I4, translation([1, 0, 0]))
    F = fundamental_from_poses(np.diag([1.0, 1.0, 1e-11]), K, I4, translation([1, 0, 0]))
    assert np.isfinite(F).all()


# ----------------------------------------------------------------------------- epipoles
def test_epipoles_of_a_forward_motion_are_the_principal_point() -> None:
    # Camera 2 straight ahead of camera 1: both epipoles at the principal point (finite).
    F = fundamental_from_poses(K, K, I4, translation([0.0, 0.0, 1.0]))
    ep = epipoles(F)
    assert isinstance(ep, Epipoles)
    assert not ep.e1_at_infinity and not ep.e2_at_infinity
    np.testing.assert_allclose(ep.e1_px(), [320.0, 240.0], atol=1e-9)
    np.testing.assert_allclose(ep.e2_px(), [320.0, 240.0], atol=1e-9)
    assert ep.e1[2] > 0 and ep.e2[2] > 0
    assert np.linalg.norm(ep.e1) == pytest.approx(1.0)


def test_epipoles_of_a_sideways_motion_are_at_infinity() -> None:
    F = fundamental_from_poses(K, K, I4, translation([-1.0, 0.0, 0.0]))
    ep = epipoles(F)
    assert ep.e1_at_infinity and ep.e2_at_infinity
    # Direction +-x, oriented so its largest entry is positive.
    np.testing.assert_allclose(ep.e1, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ep.e2, [1.0, 0.0, 0.0], atol=1e-12)
    with pytest.raises(DegenerateGeometryError, match="e1"):
        ep.e1_px()
    with pytest.raises(DegenerateGeometryError, match="e2"):
        ep.e2_px()
    # A loose tolerance treats a nearly-sideways motion as at infinity, a tight one not.
    F = fundamental_from_poses(K, K, I4, translation([-1.0, 0.0, 1e-4]))
    assert epipoles(F, tol=1e-3).e1_at_infinity
    ep = epipoles(F, tol=1e-9)
    assert not ep.e1_at_infinity and ep.e1[2] > 0
    # e1 = K C2 with C2 = (1, 0, -1e-4) in camera 1 -> u = 320 + 500 / -1e-4.
    np.testing.assert_allclose(ep.e1_px(), [320.0 - 5e6, 240.0], rtol=1e-6)
    with pytest.raises(VisionError, match="tol"):
        epipoles(F, tol=0.0)


def test_epipole_orientation_with_a_negative_third_entry() -> None:
    # e1 = (-600, -480, -2) ~ (300, 240, 1): its third entry positive after orienting.
    F = np.array([[0.0, -1.0, 240.0], [1.0, 0.0, -300.0], [0.0, 0.0, 0.0]])  # [e]x, e=(300,240,1)
    ep = epipoles(F)
    np.testing.assert_allclose(ep.e1_px(), [300.0, 240.0], atol=1e-9)
    assert ep.e1[2] > 0


def test_rank_one_F_has_no_epipoles_and_rank_tol_decides() -> None:
    F = np.outer([1.0, 2.0, 3.0], [0.5, -1.0, 2.0])
    with pytest.raises(DegenerateGeometryError, match="rank"):
        epipoles(F)
    F2 = np.diag([1.0, 1e-6, 0.0])
    assert epipoles(F2, rank_tol=1e-7) is not None
    with pytest.raises(DegenerateGeometryError):
        epipoles(F2, rank_tol=1e-6)  # s2 = rank_tol s1: refused (<=)


# ----------------------------------------------------------------------------- lines
def test_epipolar_lines_are_unit_normal_and_pass_through_matches() -> None:
    F = fundamental_from_poses(K, K, I4, translation([1.0, 0.0, 0.0]))
    uv = np.array([[100.0, 200.0], [400.0, 50.0]])
    l2 = epipolar_lines(F, uv)
    l1 = epipolar_lines_in_first(F, uv)
    # Horizontal lines v = row: (0, +-1, -+row).
    for lines in (l2, l1):
        np.testing.assert_allclose(np.abs(lines[:, 1]), 1.0)
        np.testing.assert_allclose(lines[:, 0], 0.0, atol=1e-15)
        np.testing.assert_allclose(-lines[:, 2] / lines[:, 1], [200.0, 50.0])
    # Signed distance of (u, v + 3): +-3 px.
    d = np.abs(l2[:, 0] * uv[:, 0] + l2[:, 1] * (uv[:, 1] + 3.0) + l2[:, 2])
    np.testing.assert_allclose(d, 3.0)


def test_epipolar_line_through_the_epipole_is_undefined() -> None:
    F = fundamental_from_poses(K, K, I4, translation([0.0, 0.0, 1.0]))
    with pytest.raises(DegenerateGeometryError, match=r"uv1\[1\]"):
        epipolar_lines(F, np.array([[100.0, 100.0], [320.0, 240.0]]))
    with pytest.raises(DegenerateGeometryError, match=r"uv2\[0\]"):
        epipolar_lines_in_first(F, np.array([[320.0, 240.0]]))


def test_distances_by_hand_for_horizontal_lines() -> None:
    # Sideways motion: lines are rows. A match 4 px off the row in image 2: each point is
    # 4 px from the other's line, so the symmetric distance is 4 and Sampson's is
    # |r| / sqrt(2 |(a, b)|^2) = 4 / sqrt(2) (both gradients have unit length here).
    F = fundamental_from_poses(K, K, I4, translation([1.0, 0.0, 0.0]))
    uv1 = np.array([[100.0, 200.0], [10.0, 30.0]])
    uv2 = np.array([[300.0, 204.0], [600.0, 30.0]])
    np.testing.assert_allclose(symmetric_epipolar_distance(F, uv1, uv2), [4.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(sampson_distance(F, uv1, uv2), [4.0 / math.sqrt(2), 0.0],
                               atol=1e-9)
    np.testing.assert_allclose(sampson_residual(F, uv1, uv2), [4.0 / math.sqrt(2), 0.0],
                               atol=1e-9)


def test_sampson_at_both_epipoles_is_undefined_and_the_residual_zero() -> None:
    F = fundamental_from_poses(K, K, I4, translation([0.0, 0.0, 1.0]))
    uv = np.array([[320.0, 240.0], [100.0, 100.0]])
    with pytest.raises(DegenerateGeometryError, match="point 0"):
        sampson_distance(F, uv, uv)
    # The residual's zero is exact only where F x = 0 exactly: F = [e]x with the integer
    # epipole e = (320, 240, 1) (the same F up to scale for fx = fy) makes every product
    # exact, so e x e = 0 on any CPU; the F above, built through inv(K), is zero there
    # only up to rounding, which gives |x2^T F x1| / |F x1| = O(1) px, not 0.
    Fi = np.array([[0.0, -1.0, 240.0], [1.0, 0.0, -320.0], [-240.0, 320.0, 0.0]])
    r = sampson_residual(Fi, uv, uv)
    assert r[0] == 0.0 and np.isfinite(r).all()


def generic_F():
    X1 = make_pose(rotation_from_rpy([0.0, 0.1, 0.0]), [0.0, 0.0, -2.0])
    X2 = make_pose(rotation_from_rpy([0.05, -0.2, 0.1]), [0.3, 0.1, -1.0])
    return fundamental_from_poses(K, K, X1, X2)


def test_sampson_at_rounded_epipoles_is_undefined_and_names_the_point() -> None:
    # The epipoles in floating point: F x is rounding noise there (~1e-14), not exactly 0;
    # the test is relative to |F|^2 (1 + |x|^2), so the point is still refused.
    F = generic_F()
    ep = epipoles(F)
    uv1 = np.array([[100.0, 100.0], ep.e1_px()])
    uv2 = np.array([[200.0, 150.0], ep.e2_px()])
    with pytest.raises(DegenerateGeometryError, match="point 1"):
        sampson_distance(F, uv1, uv2)


@pytest.mark.parametrize("scale", [1e-25, 1e25])
def test_distances_and_lines_do_not_depend_on_the_scale_of_F(scale: float) -> None:
    F = generic_F()
    rng = np.random.default_rng(8)
    uv1, uv2 = rng.uniform(0, 640, (5, 2)), rng.uniform(0, 480, (5, 2))
    np.testing.assert_allclose(sampson_distance(scale * F, uv1, uv2),
                               sampson_distance(F, uv1, uv2), rtol=1e-12)
    np.testing.assert_allclose(symmetric_epipolar_distance(scale * F, uv1, uv2),
                               symmetric_epipolar_distance(F, uv1, uv2), rtol=1e-12)
    np.testing.assert_allclose(epipolar_lines(scale * F, uv1), epipolar_lines(F, uv1),
                               rtol=1e-12)
    np.testing.assert_allclose(epipolar_lines_in_first(scale * F, uv2),
                               epipolar_lines_in_first(F, uv2), rtol=1e-12)


def test_line_and_distance_errors_name_the_argument() -> None:
    F = generic_F()
    x = np.zeros((3, 2))
    for bad in (np.zeros(2), np.zeros((3, 3)), np.zeros((1, 3, 2))):
        with pytest.raises(VisionError, match="uv1"):
            epipolar_lines(F, bad)
        with pytest.raises(VisionError, match="uv2"):
            epipolar_lines_in_first(F, bad)
        with pytest.raises(VisionError, match="uv2"):
            sampson_distance(F, x, bad)
        with pytest.raises(VisionError, match="uv1"):
            symmetric_epipolar_distance(F, bad, x)
    with pytest.raises(VisionError, match=r"\bF\b"):
        check_fundamental(np.full((3, 3), np.nan))


def test_check_fundamental_shape_and_zero() -> None:
    with pytest.raises(VisionError, match="G"):
        check_fundamental(np.eye(2), "G")
    with pytest.raises(DegenerateGeometryError, match="zero"):
        check_fundamental(np.zeros((3, 3)))
    with pytest.raises(VisionError, match="same shape"):
        sampson_distance(np.eye(3), np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(VisionError, match="uv1"):
        symmetric_epipolar_distance(np.eye(3), np.zeros((1, 2, 2)), np.zeros((1, 2, 2)))


# ----------------------------------------------------------------------------- parametric
def projection(Kc, X_WC):
    Xi = np.linalg.inv(X_WC)
    return Kc @ Xi[:3, :]


def test_parametric_line_at_zero_is_the_epipole_and_its_derivative_matches_fd() -> None:
    X1 = make_pose(rotation_from_rpy([0.0, 0.1, 0.0]), [0.0, 0.0, -2.0])
    X2 = make_pose(rotation_from_rpy([0.05, -0.2, 0.1]), [0.6, 0.1, -1.9])
    P1, P2 = projection(K, X1), projection(K, X2)
    C1 = X1[:3, 3]
    m1 = np.array([[300.0, 200.0], [50.0, 400.0]])
    e2 = P2 @ np.append(C1, 1.0)
    np.testing.assert_allclose(parametric_epipolar_line(P1, P2, C1, m1, 0.0),
                               np.tile(e2[:2] / e2[2], (2, 1)), atol=1e-9)
    lam = np.array([0.7, -1.3])
    h = 1e-6
    fd = (parametric_epipolar_line(P1, P2, C1, m1, lam + h)
          - parametric_epipolar_line(P1, P2, C1, m1, lam - h)) / (2 * h)
    d = epipolar_line_direction(P1, P2, C1, m1, lam)
    np.testing.assert_allclose(d, fd, rtol=1e-6)
    du = epipolar_line_direction(P1, P2, C1, m1, lam, unit=True)
    np.testing.assert_allclose(np.linalg.norm(du, axis=-1), 1.0)
    # The unit direction is parallel to the derivative, with the same sign.
    np.testing.assert_allclose(du, d / np.linalg.norm(d, axis=-1, keepdims=True), atol=1e-12)
    # The points lie on m1's epipolar line: x2^T F x1 = 0.
    F = fundamental_from_poses(K, K, X1, X2)
    m2 = parametric_epipolar_line(P1, P2, C1, m1, lam)
    r = np.einsum("ni,ij,nj->n", np.column_stack([m2, np.ones(2)]), F,
                  np.column_stack([m1, np.ones(2)]))
    np.testing.assert_allclose(r, 0.0, atol=1e-12)


def test_unit_direction_broadcasts_over_lam() -> None:
    X2 = translation([1.0, 0.0, 0.0])
    P1, P2 = projection(K, I4), projection(K, X2)
    m1 = np.array([[300.0, 200.0]])
    du = epipolar_line_direction(P1, P2, np.zeros(3), m1, np.array([[0.0], [1.0], [2.0]]),
                                 unit=True)
    assert du.shape == (3, 1, 2)
    # Sideways motion: the epipole is at infinity (e3 = 0) and every line is horizontal.
    np.testing.assert_allclose(np.abs(du[..., 0]), 1.0)
    np.testing.assert_allclose(du[..., 1], 0.0, atol=1e-15)
    with pytest.raises(DegenerateGeometryError, match="lam"):
        epipolar_line_direction(P1, P2, np.zeros(3), m1, 0.0)  # m2(0) = e2 at infinity
    assert np.isfinite(epipolar_line_direction(P1, P2, np.zeros(3), m1, 1.0)).all()
    with pytest.raises(DegenerateGeometryError, match="lam"):
        parametric_epipolar_line(P1, P2, np.zeros(3), m1, 0.0)


def test_parametric_inputs_are_checked() -> None:
    P1, P2 = projection(K, I4), projection(K, translation([1.0, 0.0, 0.0]))
    m1 = np.array([[300.0, 200.0]])
    with pytest.raises(VisionError, match="P1"):
        parametric_epipolar_line(P1[:2], P2, np.zeros(3), m1, 1.0)
    with pytest.raises(VisionError, match="P2"):
        parametric_epipolar_line(P1, np.eye(4), np.zeros(3), m1, 1.0)
    with pytest.raises(VisionError, match="C1"):
        parametric_epipolar_line(P1, P2, np.zeros(4), m1, 1.0)
    with pytest.raises(VisionError, match="C1"):
        parametric_epipolar_line(P1, P2, np.array([0.0, 0.0, 1e-6]), m1, 1.0)
    Pinf = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 0.0]])  # rank 2: 0 is "a centre"
    with pytest.raises(DegenerateGeometryError, match="P1"):
        parametric_epipolar_line(Pinf, P2, np.zeros(3), m1, 1.0)
    # m1 at the epipole of image 1 (its ray goes through camera 2's centre): no direction.
    P2f = projection(K, translation([0.0, 0.0, 1.0]))
    with pytest.raises(DegenerateGeometryError, match="m1"):
        epipolar_line_direction(P1, P2f, np.zeros(3), np.array([[320.0, 240.0]]), 1.0)


# ----------------------------------------------------------------------------- essential
def test_decompose_essential_of_a_known_pose() -> None:
    R = rotation_from_rpy([0.1, -0.2, 0.3])
    t = np.array([0.6, 0.0, 0.8])  # unit
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = 5.0 * tx @ R
    cands = decompose_essential(E)
    assert len(cands) == 4
    for Rc, tc in cands:
        np.testing.assert_allclose(Rc @ Rc.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rc) == pytest.approx(1.0)
        assert np.linalg.norm(tc) == pytest.approx(1.0)
    # Candidates 0, 1 share R; 2, 3 the other; t's alternate in sign.
    np.testing.assert_allclose(cands[0][0], cands[1][0])
    np.testing.assert_allclose(cands[2][0], cands[3][0])
    np.testing.assert_allclose(cands[0][1], -cands[1][1])
    np.testing.assert_allclose(cands[2][1], cands[0][1])
    # The true pose is among them; the other R is R turned 180 degrees about t.
    Rs = [c[0] for c in cands[::2]]
    ok = [np.allclose(Rc, R, atol=1e-9) for Rc in Rs]
    assert any(ok)
    other = Rs[ok.index(False)]
    twist = 2.0 * np.outer(t, t) - np.eye(3)  # rotation by pi about t
    np.testing.assert_allclose(other, twist @ R, atol=1e-9)
    assert any(np.allclose(tc, t, atol=1e-9) for _, tc in cands)


def test_decompose_essential_rank_checks() -> None:
    with pytest.raises(DegenerateGeometryError):
        decompose_essential(np.zeros((3, 3)))
    with pytest.raises(DegenerateGeometryError):
        decompose_essential(np.diag([1.0, 1e-9, 0.0]))  # s2 = rank_tol s1
    assert len(decompose_essential(np.diag([1.0, 1e-9, 0.0]), rank_tol=1e-10)) == 4
    with pytest.raises(VisionError, match="E"):
        decompose_essential(np.eye(4))


def test_depths_by_hand() -> None:
    # Camera 2 one metre to the right of camera 1 (t = (-1, 0, 0), R = I); a point at
    # (0, 0, 2) in camera 1 is at (-1, 0, 2) in camera 2: depths 2 and 2.
    x1 = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    x2 = np.array([[-0.5, 0.0, 1.0], [0.1, 0.0, 1.0]])  # the second: parallel rays
    lam = _depths(np.eye(3), np.array([-1.0, 0.0, 0.0]), x1, x2)
    np.testing.assert_allclose(lam[0], [2.0, 2.0], atol=1e-12)
    np.testing.assert_array_equal(lam[1], [0.0, 0.0])


def test_relative_pose_picks_the_pose_with_points_in_front() -> None:
    R = rotation_from_rpy([0.05, 0.2, -0.1])
    t = np.array([-0.8, 0.1, 0.2])
    rng = np.random.default_rng(4)
    P1 = rng.uniform([-0.5, -0.5, 2.0], [0.5, 0.5, 4.0], (7, 3))
    P2 = P1 @ R.T + t
    x1, x2 = P1[:, :2] / P1[:, 2:], P2[:, :2] / P2[:, 2:]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    for E in (tx @ R, -(tx @ R)):
        Rb, tb, n = relative_pose_from_essential(E, x1, x2)
        assert n == 7
        np.testing.assert_allclose(Rb, R, atol=1e-9)
        np.testing.assert_allclose(tb, t / np.linalg.norm(t), atol=1e-9)
    # One point: still a choice; none: refused; shapes checked.
    assert relative_pose_from_essential(tx @ R, x1[:1], x2[:1])[2] == 1
    with pytest.raises(VisionError):
        relative_pose_from_essential(tx @ R, x1[:0], x2[:0])
    with pytest.raises(VisionError):
        relative_pose_from_essential(tx @ R, x1, x2[:3])


def test_relative_pose_ties_go_to_the_first_candidate() -> None:
    # Correspondences on the baseline direction's parallel rays: x1 = x2 = (0, 0) with a pure
    # x translation; every candidate sees parallel rays (depths 0): a tie at 0 points, and
    # the first candidate of decompose_essential is returned.
    E = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # [t]x with t = (1, 0, 0)
    R, t, n = relative_pose_from_essential(E, np.zeros((2, 2)), np.zeros((2, 2)))
    R0, t0 = decompose_essential(E)[0]
    assert n == 0
    np.testing.assert_array_equal(R, R0)
    np.testing.assert_array_equal(t, t0)


def test_relative_pose_and_decompose_errors_name_the_argument() -> None:
    E = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    x = np.zeros((3, 2))
    with pytest.raises(VisionError, match="x2n"):
        relative_pose_from_essential(E, x, np.zeros((3, 3)))
    with pytest.raises(VisionError, match="x1n"):
        relative_pose_from_essential(E, np.zeros(2), x)
    with pytest.raises(VisionError, match="x1n"):
        relative_pose_from_essential(E, x, np.zeros((2, 2)))  # different counts
    with pytest.raises(VisionError, match="x1n"):
        relative_pose_from_essential(E, x[:0], x[:0])
    with pytest.raises(VisionError, match=r"\bE\b"):
        decompose_essential(np.full((3, 3), np.nan))


def test_depths_parallel_ray_test_does_not_depend_on_the_vectors_lengths() -> None:
    # Rays 3e-7 rad apart (sin^2 = 1e-13, parallel to within the 1e-12 relative test) give
    # zero depths; scaling either homogeneous vector by 1000 does not change that.
    th = 3.16e-7
    x1 = np.array([[0.0, 0.0, 1.0]])
    x2 = np.array([[math.sin(th), 0.0, math.cos(th)]])
    t = np.array([-1.0, 0.0, 0.0])
    for a, b in ((x1, x2), (1e3 * x1, x2), (x1, 1e3 * x2)):
        np.testing.assert_array_equal(_depths(np.eye(3), t, a, b), [[0.0, 0.0]])
    # 0.1 rad apart: real depths, lam1 scaling as 1 / |x1|.
    x2 = np.array([[math.sin(0.1), 0.0, math.cos(0.1)]])
    lam = _depths(np.eye(3), t, x1, x2)
    np.testing.assert_allclose(_depths(np.eye(3), t, 1e3 * x1, x2), lam / [1e3, 1.0], rtol=1e-9)


def test_epipolar_orient_by_hand() -> None:
    from vision.epipolar import _orient

    np.testing.assert_array_equal(_orient(np.array([-1.0, 0.0, 0.0]), 1e-9), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(_orient(np.array([0.1, -0.9, 0.0]), 1e-9), [-0.1, 0.9, 0.0])
    np.testing.assert_array_equal(_orient(np.array([0.6, 0.0, -0.8]), 1e-9), [-0.6, 0.0, 0.8])


def test_intrinsics_singularity_test_is_relative_to_the_largest_singular_value() -> None:
    # s = (1e3, 1, 1e-10): s3 / s1 = 1e-13 <= 1e-12, refused although s3 / s2 = 1e-10.
    Kbad = np.diag([1e3, 1.0, 1e-10])
    with pytest.raises(VisionError, match="K1"):
        fundamental_from_poses(Kbad, K, I4, translation([1, 0, 0]))
    with pytest.raises(VisionError, match="K2"):
        fundamental_to_normalized(np.eye(3), K, Kbad)
    with pytest.raises(VisionError, match="K1"):
        fundamental_to_normalized(np.eye(3), np.full((3, 3), np.nan), K)
    with pytest.raises(VisionError, match="K2"):
        fundamental_to_normalized(np.eye(3), K, np.full((3, 3), np.nan))


def test_pose_errors_name_the_pose_and_refuse_one_batch() -> None:
    X2 = translation([1.0, 0.0, 0.0])
    with pytest.raises(VisionError, match="X_WC1"):
        essential_from_poses(np.full((4, 4), np.nan), X2)
    with pytest.raises(VisionError, match="X_WC2"):
        essential_from_poses(I4, np.full((4, 4), np.nan))
    with pytest.raises(VisionError):
        essential_from_poses(np.stack([I4, I4]), X2)
    with pytest.raises(VisionError):
        essential_from_poses(I4, np.stack([X2, X2]))


def test_parametric_line_errors_name_the_argument() -> None:
    P1, P2 = projection(K, I4), projection(K, translation([1.0, 0.0, 0.5]))
    m1 = np.array([[300.0, 200.0]])
    nan34 = np.full((3, 4), np.nan)
    for f in (parametric_epipolar_line, epipolar_line_direction):
        with pytest.raises(VisionError, match="P1"):
            f(nan34, P2, np.zeros(3), m1, 1.0)
        with pytest.raises(VisionError, match="P2"):
            f(P1, nan34, np.zeros(3), m1, 1.0)
        with pytest.raises(VisionError, match="C1"):
            f(P1, P2, np.full(3, np.nan), m1, 1.0)
        with pytest.raises(VisionError, match="m1"):
            f(P1, P2, np.zeros(3), np.array([[np.nan, 0.0]]), 1.0)
        with pytest.raises(VisionError, match="m1"):
            f(P1, P2, np.zeros(3), np.zeros((1, 3)), 1.0)
        with pytest.raises(VisionError, match="lam"):
            f(P1, P2, np.zeros(3), m1, np.nan)


@pytest.mark.parametrize("k1,k2", [(1e-10, 1.0), (1e10, 1.0), (1.0, 1e-10), (1.0, 1e10)])
def test_parametric_line_does_not_depend_on_the_scale_of_P1_P2(k1: float, k2: float) -> None:
    # P1, P2 are defined up to scale: m2 = k2 (e2 + lam / k1 v), the same points at k1 lam.
    X1 = make_pose(rotation_from_rpy([0.0, 0.1, 0.0]), [1e5, 0.0, -2.0])  # far from the origin
    X2 = make_pose(rotation_from_rpy([0.05, -0.2, 0.1]), [1e5 + 0.6, 0.1, -1.9])
    P1, P2 = projection(K, X1), projection(K, X2)
    C1 = X1[:3, 3]
    m1 = np.array([[300.0, 200.0], [50.0, 400.0]])
    for lam in (0.7, 1e6):
        ref = parametric_epipolar_line(P1, P2, C1, m1, lam)
        got = parametric_epipolar_line(k1 * P1, k2 * P2, C1, m1, k1 * lam)
        np.testing.assert_allclose(got, ref, rtol=1e-9)
        du = epipolar_line_direction(P1, P2, C1, m1, lam, unit=True)
        np.testing.assert_allclose(
            epipolar_line_direction(k1 * P1, k2 * P2, C1, m1, k1 * lam, unit=True), du,
            atol=1e-9)
        # d m2 / d lam' at lam' = k1 lam is (d m2 / d lam) / k1.
        d = epipolar_line_direction(P1, P2, C1, m1, lam)
        np.testing.assert_allclose(
            epipolar_line_direction(k1 * P1, k2 * P2, C1, m1, k1 * lam), d / k1, rtol=1e-9)


def test_parametric_line_and_direction_for_a_batch_of_points() -> None:
    # m1 (B, N, 2) with lam (B, N): the same as point by point.
    X2 = make_pose(rotation_from_rpy([0.05, -0.2, 0.1]), [0.6, 0.1, 0.3])
    P1, P2 = projection(K, I4), projection(K, X2)
    m1 = np.array([[[300.0, 200.0], [50.0, 400.0]], [[600.0, 20.0], [320.0, 240.0]]])
    lam = np.array([[0.5, 2.0], [-1.0, 3.0]])
    m2 = parametric_epipolar_line(P1, P2, np.zeros(3), m1, lam)
    d = epipolar_line_direction(P1, P2, np.zeros(3), m1, lam)
    du = epipolar_line_direction(P1, P2, np.zeros(3), m1, lam, unit=True)
    assert m2.shape == d.shape == du.shape == (2, 2, 2)
    for b in range(2):
        for i in range(2):
            one = m1[b, i][None]
            np.testing.assert_allclose(m2[b, i], parametric_epipolar_line(
                P1, P2, np.zeros(3), one, lam[b, i])[0], rtol=1e-12)
            np.testing.assert_allclose(d[b, i], epipolar_line_direction(
                P1, P2, np.zeros(3), one, lam[b, i])[0], rtol=1e-12)
            np.testing.assert_allclose(du[b, i], epipolar_line_direction(
                P1, P2, np.zeros(3), one, lam[b, i], unit=True)[0], rtol=1e-12)
