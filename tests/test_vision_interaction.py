"""Interaction matrices (vision.interaction) against central finite differences of the
projection of a point moved by the camera twist, and one point's rows by hand."""

from __future__ import annotations

import numpy as np
import pytest

from vision.camera import PinholeCamera
from vision.errors import DegenerateGeometryError, NonFiniteInputError, VisionError
from vision.interaction import (
    interaction_matrix,
    interaction_matrix_normalized,
    interaction_matrix_unchecked,
)

CAM = PinholeCamera(700.0, 650.0, 310.0, 250.0, 640, 480)  # fx != fy, cx, cy off-centre


def fd_pixel_jacobian(P: np.ndarray, fx: float, fy: float, h: float = 1e-6) -> np.ndarray:
    """d(u, v)/dV (2N, 6) by central differences: a static point seen from a camera with twist
    V = [v; w] in C moves in C as dP/dt = -v - w x P; u = fx X / Z + cx."""
    cols = []
    for k in range(6):
        V = np.zeros(6)
        V[k] = 1.0

        def uv(t: float, V=V) -> np.ndarray:
            Q = P + t * (-V[:3] - np.cross(V[3:], P))
            return np.stack([fx * Q[:, 0] / Q[:, 2], fy * Q[:, 1] / Q[:, 2]], -1).ravel()

        cols.append((uv(h) - uv(-h)) / (2 * h))
    return np.stack(cols, -1)


POINTS = np.array([[0.1, -0.05, 0.8], [-0.2, 0.15, 1.3], [0.03, 0.3, 0.6]])


def test_pixel_interaction_matrix_is_the_finite_difference_jacobian() -> None:
    uv = np.stack([CAM.fx * POINTS[:, 0] / POINTS[:, 2] + CAM.cx,
                   CAM.fy * POINTS[:, 1] / POINTS[:, 2] + CAM.cy], -1)
    L = interaction_matrix(uv, POINTS[:, 2], CAM)
    assert L.shape == (6, 6)
    # Central differences with h = 1e-6 on a ~700 px scale: error ~ h^2 u''' ~ 1e-9 px,
    # rounding ~ 1e-16 * 700 / 1e-6 ~ 1e-7.
    np.testing.assert_allclose(L, fd_pixel_jacobian(POINTS, CAM.fx, CAM.fy), atol=1e-5)
    Lu = interaction_matrix_unchecked(uv, POINTS[:, 2], CAM.fx, CAM.fy, CAM.cx, CAM.cy)
    np.testing.assert_allclose(Lu, fd_pixel_jacobian(POINTS, CAM.fx, CAM.fy), atol=1e-5)


def test_normalized_interaction_matrix_is_the_unit_focal_jacobian() -> None:
    xy = POINTS[:, :2] / POINTS[:, 2:]
    L = interaction_matrix_normalized(xy, POINTS[:, 2])
    np.testing.assert_allclose(L, fd_pixel_jacobian(POINTS, 1.0, 1.0), atol=1e-8)


def test_normalized_rows_written_out_for_one_point() -> None:
    # x = 0.5, y = -0.25, Z = 2: the chapter's rows with the numbers substituted by hand.
    L = interaction_matrix_normalized(np.array([[0.5, -0.25]]), np.array([2.0]))
    np.testing.assert_allclose(L, [[-0.5, 0.0, 0.25, -0.125, -1.25, -0.25],
                                   [0.0, -0.5, -0.125, 1.0625, 0.125, -0.5]], atol=1e-15)


def test_batched_points_give_stacked_per_point_rows() -> None:
    rng = np.random.default_rng(2)
    xy = rng.normal(size=(2, 3, 4, 2)) * 0.3
    Z = rng.uniform(0.5, 2.0, size=(2, 3, 4))
    L = interaction_matrix_normalized(xy, Z)
    assert L.shape == (2, 3, 8, 6)
    for idx in np.ndindex(2, 3):
        P = np.concatenate([xy[idx] * Z[idx][:, None], Z[idx][:, None]], -1)
        np.testing.assert_allclose(L[idx], fd_pixel_jacobian(P, 1.0, 1.0), atol=1e-7)
    uv = CAM.to_pixels(xy)
    Lp = interaction_matrix(uv, Z, CAM)
    assert Lp.shape == (2, 3, 8, 6)
    np.testing.assert_allclose(Lp[..., 0::2, :], CAM.fx * L[..., 0::2, :], rtol=1e-12)
    np.testing.assert_allclose(Lp[..., 1::2, :], CAM.fy * L[..., 1::2, :], rtol=1e-12)


def test_depth_shape_and_sign_are_checked() -> None:
    xy = np.zeros((3, 2))
    with pytest.raises(VisionError, match="Z"):
        interaction_matrix_normalized(xy, np.ones(2))
    with pytest.raises(VisionError, match="Z"):
        interaction_matrix_normalized(xy, np.ones((1, 3)))
    for bad in (0.0, -1.0):
        with pytest.raises(DegenerateGeometryError, match=r"index \(1,\)"):
            interaction_matrix_normalized(xy, np.array([1.0, bad, 1.0]))
    with pytest.raises(NonFiniteInputError):
        interaction_matrix_normalized(xy, np.array([1.0, np.nan, 1.0]))
    with pytest.raises(VisionError):
        interaction_matrix_normalized(np.zeros(2), np.ones(1))  # one point needs (1, 2)
    with pytest.raises(VisionError, match="xy"):
        interaction_matrix_normalized(np.zeros(2), np.array(1.0))
    with pytest.raises(VisionError, match="xy"):
        interaction_matrix_normalized(np.zeros((3, 3)), np.ones(3))
    with pytest.raises(NonFiniteInputError, match="xy"):
        interaction_matrix_normalized(np.array([[np.nan, 0.0]]), np.ones(1))
    # A tiny positive depth is accepted, but 1/Z overflowing is reported.
    assert np.isfinite(interaction_matrix_normalized(xy, np.full(3, 1e-300))).all()
    with np.errstate(all="ignore"), pytest.raises(NonFiniteInputError):
        interaction_matrix_normalized(xy, np.full(3, 1e-320))
    with np.errstate(all="ignore"), pytest.raises(NonFiniteInputError):
        interaction_matrix(np.full((3, 2), 1e300), np.ones(3), CAM)  # x y overflows


def test_unchecked_kernel_rows_for_one_point_by_hand() -> None:
    """x = 1, y = 2, Z = 1 (u = fx + cx, v = 2 fy + cy) at (fx, fy) = (2, 3): the rows of the
    module's L times fx and fy: [-1, 0, 1, 2, -2, 2] * 2 and [0, -1, 2, 5, -2, -1] * 3."""
    uv = np.array([[2.0 + 5.0, 6.0 - 1.0]])
    L = interaction_matrix_unchecked(uv, np.array([1.0]), 2.0, 3.0, 5.0, -1.0)
    np.testing.assert_allclose(L, [[-2, 0, 2, 4, -4, 4], [0, -3, 6, 15, -6, -3]], atol=1e-15)


def test_unchecked_kernel_at_other_intrinsics_matches_finite_differences() -> None:
    uv = np.stack([500.0 * POINTS[:, 0] / POINTS[:, 2] + 20.0,
                   400.0 * POINTS[:, 1] / POINTS[:, 2] - 10.0], -1)
    L = interaction_matrix_unchecked(uv, POINTS[:, 2], 500.0, 400.0, 20.0, -10.0)
    np.testing.assert_allclose(L, fd_pixel_jacobian(POINTS, 500.0, 400.0), atol=1e-5)
