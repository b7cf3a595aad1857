"""Rotations and poses (vision.transforms) against scipy's Rotation and hand-built matrices,
at the documented tolerances and branch boundaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.errors import VisionError
from vision.transforms import (
    axis_angle_from_rotation,
    axis_angle_unchecked,
    camera_pose_error,
    camera_pose_error_unchecked,
    check_pose,
    invert_pose,
    is_rotation,
    make_pose,
    rotation_from_axis_angle,
    rotation_from_rpy,
    rpy_from_rotation,
    skew,
    transform_points,
)


def rotvecs() -> np.ndarray:
    """Rotation vectors over the whole range, including both sides of pi/2 and near pi."""
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(14, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    thetas = np.array([0.0, 1e-9, 0.3, 1.2, math.pi / 2 - 1e-6, math.pi / 2 + 1e-6, 2.0, 2.8,
                       math.pi - 1e-4, math.pi - 1e-9, 1.0, 0.7, 3.0, 1.6])
    return axes * thetas[:, None]


def test_axis_angle_matches_scipy_on_both_branches() -> None:
    w = rotvecs()
    R = Rotation.from_rotvec(w).as_matrix()
    got = axis_angle_from_rotation(R)
    np.testing.assert_allclose(got, w, atol=2e-8)  # near pi the axis is ~1e-8 accurate
    for Ri, wi in zip(R, w, strict=True):
        np.testing.assert_allclose(axis_angle_unchecked(Ri), wi, atol=2e-8)
        np.testing.assert_allclose(axis_angle_from_rotation(Ri), wi, atol=2e-8)
    assert axis_angle_unchecked(np.eye(3)) == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("axis", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.6, 0.0, -0.8],
                                  [0.0, -0.6, 0.8], [-0.48, 0.6, 0.64]])
def test_axis_angle_at_pi_along_each_axis(axis) -> None:
    a = np.array(axis)
    R = 2.0 * np.outer(a, a) - np.eye(3)  # rotation by pi about a
    for got in (axis_angle_from_rotation(R), np.array(axis_angle_unchecked(R))):
        assert np.linalg.norm(got) == pytest.approx(math.pi)
        # Either sign is valid at pi.
        assert min(np.linalg.norm(got - math.pi * a), np.linalg.norm(got + math.pi * a)) < 1e-9


def test_axis_angle_large_angle_sign_follows_the_rotation() -> None:
    # theta = 2.5 about +a and about -a: the vector must point along the true axis.
    for a in ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.6, -0.8, 0.0], [-0.36, 0.48, 0.8],
              [0.0, 0.8, -0.6], [-0.8, 0.0, 0.6]):
        w = 2.5 * np.array(a)
        R = Rotation.from_rotvec(w).as_matrix()
        np.testing.assert_allclose(axis_angle_from_rotation(R), w, atol=1e-12)
        np.testing.assert_allclose(axis_angle_unchecked(R), w, atol=1e-12)


def test_rotation_from_axis_angle_matches_scipy() -> None:
    w = rotvecs()
    np.testing.assert_allclose(rotation_from_axis_angle(w), Rotation.from_rotvec(w).as_matrix(),
                               atol=1e-14)
    np.testing.assert_array_equal(rotation_from_axis_angle(np.zeros(3)), np.eye(3))


def test_rpy_at_gimbal_lock_both_signs() -> None:
    for pitch in (math.pi / 2, -math.pi / 2):
        for roll, yaw in ((0.3, 0.0), (0.3, 0.5), (-1.0, 2.0)):
            R = rotation_from_rpy(np.array([roll, pitch, yaw]))
            rpy = rpy_from_rotation(R)
            assert rpy[2] == 0.0 and rpy[1] == pytest.approx(pitch)
            np.testing.assert_allclose(rotation_from_rpy(rpy), R, atol=1e-12)
    # Just off the lock (cos pitch = 1e-8 > 1e-10): the ordinary branch, yaw recovered.
    rpy = np.array([0.2, math.pi / 2 - 1e-8, 0.4])
    got = rpy_from_rotation(rotation_from_rpy(rpy))
    np.testing.assert_allclose(rotation_from_rpy(got), rotation_from_rpy(rpy), atol=1e-12)
    assert got[2] != 0.0


def test_rpy_matches_scipy_extrinsic_xyz() -> None:
    rpy = np.array([[0.1, -0.4, 2.0], [-2.5, 1.2, -0.3], [3.0, -1.5, 1.0]])
    ref = Rotation.from_euler("xyz", rpy).as_matrix()  # extrinsic x, y, z = Rz Ry Rx
    np.testing.assert_allclose(rotation_from_rpy(rpy), ref, atol=1e-14)
    np.testing.assert_allclose(rpy_from_rotation(ref), rpy, atol=1e-12)


def test_is_rotation_tolerance_determinant_and_bad_input() -> None:
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    assert is_rotation(R) is True
    assert is_rotation(-R) is False  # det -1
    assert is_rotation(np.diag([1.0, 1.0, -1.0])) is False
    # R (1 + e): R^T R - I = (2e + e^2) I.
    assert is_rotation(R * (1 + 4e-10)) is True  # 8e-10 <= 1e-9
    assert is_rotation(R * (1 + 6e-10)) is False  # 1.2e-9 > 1e-9
    assert is_rotation(R * (1 + 6e-10), tol=2e-9) is True
    assert is_rotation(np.eye(4)) is False
    assert is_rotation(np.ones(3)) is False
    bad = R.copy()
    bad[0, 0] = np.nan
    assert is_rotation(bad) is False
    got = is_rotation(np.stack([R, -R, bad, np.eye(3)]))
    assert got.dtype == bool and got.tolist() == [True, False, False, True]


def test_make_pose_broadcasts_and_checks_the_rotation() -> None:
    R = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    X = make_pose(R, np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    assert X.shape == (2, 4, 4)
    np.testing.assert_array_equal(X[:, :3, :3], [R, R])
    np.testing.assert_array_equal(X[1, :3, 3], [4, 5, 6])
    np.testing.assert_array_equal(X[:, 3], [[0, 0, 0, 1]] * 2)
    make_pose(R * (1 + 4e-7), np.zeros(3))  # within the 1e-6 rotation tolerance
    with pytest.raises(VisionError, match="R"):
        make_pose(R * (1 + 1e-6), np.zeros(3))  # 2e-6 > 1e-6


def test_check_pose_last_row_tolerance() -> None:
    X = np.eye(4)
    X[3, 3] = 1.0 + 5e-13
    check_pose(X, "X")
    X[3, 3] = 1.0 + 5e-12
    with pytest.raises(VisionError, match="last row"):
        check_pose(X, "X")
    X = np.eye(4)
    X[3, 0] = -2e-12
    with pytest.raises(VisionError, match="last row"):
        check_pose(X, "X")
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(VisionError, match=r"Y\[:3, :3\]"):
        check_pose(X, "Y")


def test_invert_and_transform_against_numpy() -> None:
    rng = np.random.default_rng(5)
    R = Rotation.from_rotvec(rng.normal(size=(3, 3))).as_matrix()
    X = make_pose(R, rng.normal(size=(3, 3)))
    np.testing.assert_allclose(invert_pose(X), np.linalg.inv(X), atol=1e-14)
    p = rng.normal(size=(3, 5, 3))
    got = transform_points(X, p)
    for b in range(3):
        ref = (np.column_stack([p[b], np.ones(5)]) @ X[b].T)[:, :3]
        np.testing.assert_allclose(got[b], ref, atol=1e-14)
    # One pose, points of any leading shape.
    q = rng.normal(size=(2, 4, 3))
    ref = q @ X[0, :3, :3].T + X[0, :3, 3]
    np.testing.assert_allclose(transform_points(X[0], q), ref, atol=1e-14)
    with pytest.raises(VisionError, match="p_BP"):
        transform_points(X, p[0])  # a batch of poses needs (B, N, 3)


def test_skew_by_hand() -> None:
    np.testing.assert_array_equal(skew(np.array([1.0, 2.0, 3.0])),
                                  [[0, -3, 2], [3, 0, -1], [-2, 1, 0]])


def test_camera_pose_error_of_known_poses() -> None:
    # Desired pose at the origin; camera 1 m along x_W, turned 0.4 rad about z:
    # p_CdC in C = R_WC^T (1, 0, 0); theta u of R_CdC = R_WCd^T R_WC = Rz(0.4): (0, 0, 0.4).
    R = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix()
    X_WC = make_pose(R, np.array([1.0, 0.0, 0.0]))
    X_WCd = np.eye(4)
    expected = np.concatenate([R.T @ [1.0, 0.0, 0.0], [0.0, 0.0, 0.4]])
    np.testing.assert_allclose(camera_pose_error(X_WC, X_WCd), expected, atol=1e-14)
    np.testing.assert_allclose(camera_pose_error_unchecked(X_WC, X_WCd), expected, atol=1e-14)
    # Desired pose rotated too: the error rotation is relative, R_WCd^T R_WC.
    Rd = Rotation.from_rotvec([0.0, 0.0, 0.1]).as_matrix()
    X_WCd = make_pose(Rd, np.array([0.0, 2.0, 0.0]))
    expected = np.concatenate([R.T @ [1.0, -2.0, 0.0], [0.0, 0.0, 0.3]])
    np.testing.assert_allclose(camera_pose_error(X_WC, X_WCd), expected, atol=1e-14)
    np.testing.assert_allclose(camera_pose_error_unchecked(X_WC, X_WCd), expected, atol=1e-14)


def test_rotation_errors_name_the_argument() -> None:
    for f in (rpy_from_rotation, axis_angle_from_rotation):
        with pytest.raises(VisionError, match=r"\bR\b"):
            f(np.full((3, 3), np.nan))
        with pytest.raises(VisionError, match=r"\bR\b"):
            f(2.0 * np.eye(3))


def test_transform_errors_name_the_argument_and_check_shapes() -> None:
    with pytest.raises(VisionError, match=r"\bw\b"):
        rotation_from_axis_angle(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(VisionError, match="rpy"):
        rotation_from_rpy(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(VisionError, match="rpy"):
        rotation_from_rpy(np.zeros(4))
    with pytest.raises(VisionError, match=r"\bR\b"):
        make_pose(2.0 * np.eye(3), np.zeros(3))
    with pytest.raises(VisionError, match=r"\bp\b"):
        make_pose(np.eye(3), np.zeros(4))
    with pytest.raises(VisionError, match="X_AB"):
        transform_points(2.0 * np.eye(4), np.zeros((1, 3)))
    with pytest.raises(VisionError, match="p_BP"):
        transform_points(np.eye(4), np.zeros((2, 4)))
    with pytest.raises(VisionError, match="p_BP"):
        transform_points(np.eye(4), np.array([[np.inf, 0.0, 0.0]]))


def test_make_pose_broadcasts_a_batch_of_rotations_over_one_translation() -> None:
    R = Rotation.from_rotvec([[0.0, 0.0, 0.5], [0.3, 0.0, 0.0]]).as_matrix()
    X = make_pose(R, np.array([1.0, 2.0, 3.0]))
    assert X.shape == (2, 4, 4)
    np.testing.assert_array_equal(X[:, :3, :3], R)
    np.testing.assert_array_equal(X[:, :3, 3], [[1, 2, 3], [1, 2, 3]])
    X = make_pose(R[None], np.zeros((3, 1, 3)))  # (1, 2) with (3, 1): (3, 2)
    assert X.shape == (3, 2, 4, 4)


def test_check_pose_and_skew_name_the_argument_and_check_shapes() -> None:
    with pytest.raises(VisionError, match="Y"):
        check_pose(np.full((4, 4), np.nan), "Y")
    with pytest.raises(VisionError, match="Y"):
        check_pose(np.eye(3), "Y")
    with pytest.raises(VisionError, match=r"\bw\b"):
        skew(np.array([np.nan, 0.0, 0.0]))
