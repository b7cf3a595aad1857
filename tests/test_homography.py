"""The virtual-plane homography and its decomposition (vision/homography.py) on known poses:
H = R_CCd + p_CCd n^T / d written out, a fourth point of the plane transferred by it, the
pose recovered, OpenCV's decomposeHomographyMat as a peer, and the degenerate triples."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.errors import DegenerateGeometryError, VisionError
from vision.homography import (
    decompose_homography_known_normal,
    nearest_rotation,
    plane_through,
    virtual_plane_homography,
)

R_CCd = Rotation.from_euler("xyz", [0.2, -0.3, 1.2]).as_matrix()
p_CCd = np.array([0.05, -0.03, 0.08])
P_Cd = np.array([[0.06, 0.04, 0.45], [-0.07, 0.05, 0.50], [0.01, -0.06, 0.40]])  # 3 marks


def _views(P_d):
    P_c = P_d @ R_CCd.T + p_CCd
    return P_d[:, :2] / P_d[:, 2:], P_c[:, :2] / P_c[:, 2:], P_d[:, 2], P_c[:, 2]


def test_plane_through_three_points_by_hand():
    # The plane z = 0.5 through three points: n = (0, 0, 1), d = 0.5, whatever their order.
    P = np.array([[0.1, 0.0, 0.5], [0.0, 0.1, 0.5], [-0.1, -0.1, 0.5]])
    for Q in (P, P[::-1]):
        n, d = plane_through(Q)
        np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-15)
        assert d == pytest.approx(0.5, abs=1e-15)
    # The plane x + z = 1 (tilted 45 deg): n = (1, 0, 1)/sqrt(2), d = 1/sqrt(2).
    n, d = plane_through(np.array([[0.0, 0.0, 1.0], [0.5, 0.3, 0.5], [0.0, -0.2, 1.0]]))
    np.testing.assert_allclose(n, np.array([1.0, 0.0, 1.0]) / np.sqrt(2), atol=1e-15)
    assert d == pytest.approx(1 / np.sqrt(2), abs=1e-15)


def test_homography_is_R_plus_t_n_over_d_and_transfers_a_fourth_point_of_the_plane():
    xy_d, xy, Zd, Z = _views(P_Cd)
    H = virtual_plane_homography(xy_d, xy, Z / Zd)
    n, d = plane_through(P_Cd)
    np.testing.assert_allclose(H, R_CCd + np.outer(p_CCd, n) / d, atol=1e-12)
    # A fourth point on the same plane (an affine combination) maps through H.
    P4 = 0.5 * P_Cd[0] + 0.8 * P_Cd[1] - 0.3 * P_Cd[2]
    m4 = H @ (P4 / P4[2])
    P4_c = R_CCd @ P4 + p_CCd
    np.testing.assert_allclose(m4[:2] / m4[2], P4_c[:2] / P4_c[2], atol=1e-12)
    # ... with the depth ratio Z / Z_d as H's scale (Malis et al. 1999).
    assert m4[2] == pytest.approx(P4_c[2] / P4[2], abs=1e-12)


def test_the_decomposition_recovers_the_pose_and_agrees_with_opencv():
    xy_d, xy, Zd, Z = _views(P_Cd)
    H = virtual_plane_homography(xy_d, xy, Z / Zd)
    n, d = plane_through(P_Cd)
    R, p = decompose_homography_known_normal(H, n, d)
    np.testing.assert_allclose(R, R_CCd, atol=1e-12)
    np.testing.assert_allclose(p, p_CCd, atol=1e-12)
    # OpenCV (K = I: H is already Euclidean) lists up to 4 (R, t/d, n): one is ours.
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
    err = [np.abs(Rc - R).max() + np.abs(tc.ravel() - p / d).max() + np.abs(nc.ravel() - n).max()
           for Rc, tc, nc in zip(Rs, ts, ns, strict=True)]
    assert min(err) < 1e-9


def test_a_pure_rotation_about_the_optical_axis_gives_H_equal_to_R():
    """No translation: H = R (for any plane), here a 100 deg turn about z."""
    Rz = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(100.0)]).as_matrix()
    P_c = P_Cd @ Rz.T
    xy_d, xy = P_Cd[:, :2] / P_Cd[:, 2:], P_c[:, :2] / P_c[:, 2:]
    H = virtual_plane_homography(xy_d, xy, P_c[:, 2] / P_Cd[:, 2])
    np.testing.assert_allclose(H, Rz, atol=1e-12)
    R, p = decompose_homography_known_normal(H, *plane_through(P_Cd))
    np.testing.assert_allclose(R, Rz, atol=1e-12)
    np.testing.assert_allclose(p, 0.0, atol=1e-12)


def test_nearest_rotation_projects_a_perturbed_rotation_and_keeps_det_plus_one():
    A = R_CCd + 1e-3 * np.array([[0.3, -0.1, 0.2], [0.0, 0.4, -0.2], [0.1, 0.1, -0.3]])
    R = nearest_rotation(A)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(R - R_CCd).max() < 2e-3
    # A reflection's nearest rotation flips the smallest direction (det +1).
    assert np.linalg.det(nearest_rotation(np.diag([1.0, 1.0, -1.0]))) == pytest.approx(1.0)


def test_degenerate_triples_are_refused_by_name():
    collinear = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.5], [0.2, 0.0, 0.5]])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        plane_through(collinear)
    through_centre = np.array([[0.1, 0.0, 0.5], [0.0, 0.1, 0.5], [0.1, 0.1, 1.0]])
    with pytest.raises(DegenerateGeometryError, match="camera centre"):
        plane_through(through_centre)
    xy = collinear[:, :2] / collinear[:, 2:]
    with pytest.raises(DegenerateGeometryError, match="collinear in the desired image"):
        virtual_plane_homography(xy, xy, np.ones(3))
    xy_d, xy2, _, _ = _views(P_Cd)
    with pytest.raises(VisionError, match="depth_ratio"):
        virtual_plane_homography(xy_d, xy2, np.array([1.0, -1.0, 1.0]))
    with pytest.raises(VisionError, match="shape"):
        virtual_plane_homography(xy_d[:2], xy2[:2], np.ones(2))
    with pytest.raises(VisionError, match="unit normal"):
        decompose_homography_known_normal(np.eye(3), np.array([0.0, 0.0, 2.0]), 0.5)
    with pytest.raises(VisionError, match="distance"):
        decompose_homography_known_normal(np.eye(3), np.array([0.0, 0.0, 1.0]), 0.0)


def test_a_near_collinear_triple_is_refused_whatever_its_image_size():
    """Collinearity is judged scale-free: |det [m1 m2 m3]| / (|m1| |m2| |m3|) of the columns
    m = (x, y, 1) (the sine-like spread), so three marks 2e-9 off a line far out in the image
    are refused. By hand, for (0, 0), (10, 0), (20, e): det = 10 e, the norms 1, sqrt(101),
    sqrt(401 + e^2): spread = 10 e / 201.25 = 5.0e-10 for e = 1.006e-8 (<= 1e-9: refused),
    5.0e-8 for e = 1.006e-6 (accepted)."""
    for e, refused in ((1.006e-8, True), (1.006e-6, False)):
        xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, e]])
        if refused:
            with pytest.raises(DegenerateGeometryError, match="collinear in the desired image"):
                virtual_plane_homography(xy, xy, np.ones(3))
        else:
            np.testing.assert_allclose(virtual_plane_homography(xy, xy, np.ones(3)), np.eye(3),
                                       atol=1e-6)
