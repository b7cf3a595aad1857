"""PinholeCamera (vision.camera) at the edges of its documented ranges, and the shared input
checks (vision._checks), with expected values written out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision._checks import (
    as_array,
    check_finite,
    check_finite_scalar,
    check_positive_scalar,
    finite_result,
    homogeneous,
)
from vision.camera import PinholeCamera
from vision.errors import NonFiniteInputError, VisionError
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(500.0, 400.0, 320.0, 240.0, 640, 480)


def test_intrinsics_are_stored_as_floats_and_sizes_as_ints() -> None:
    cam = PinholeCamera(np.float32(500), 400, np.int64(3), -2, np.int32(64), 48)
    assert type(cam.fx) is float and type(cam.fy) is float
    assert type(cam.cx) is float and cam.cx == 3.0 and cam.cy == -2.0  # any finite cx, cy
    assert type(cam.width) is int and type(cam.height) is int
    assert (cam.width, cam.height) == (64, 48)
    assert PinholeCamera(1e-3, 1e-3, 0, 0, 1, 1).width == 1  # one pixel is fine


@pytest.mark.parametrize("kw", [dict(height=True), dict(width=0), dict(height=-3),
                                dict(width=2.0), dict(height="48")])
def test_image_size_must_be_a_positive_integer(kw) -> None:
    args = dict(fx=500, fy=500, cx=0, cy=0, width=64, height=48) | kw
    with pytest.raises(VisionError, match=next(iter(kw))):
        PinholeCamera(**args)


def test_intrinsics_whose_inverse_overflows_are_refused() -> None:
    # cx / fx = 1e300 / 1e-10 overflows: K^-1 is not representable.
    with pytest.raises(VisionError, match="invertible"):
        PinholeCamera(1e-10, 1.0, 1e300, 0.0, 64, 48)
    with pytest.raises(VisionError, match="invertible"):
        PinholeCamera(1.0, 1e-10, 0.0, -1e300, 64, 48)
    with pytest.raises(VisionError, match="cy"):
        PinholeCamera(1.0, 1.0, 0.0, "a", 64, 48)


def test_K_and_K_inv_written_out() -> None:
    np.testing.assert_array_equal(CAM.K, [[500, 0, 320], [0, 400, 240], [0, 0, 1]])
    np.testing.assert_allclose(CAM.K_inv, [[1 / 500, 0, -320 / 500], [0, 1 / 400, -240 / 400],
                                           [0, 0, 1]], rtol=1e-15)


def test_from_fov_by_hand_and_its_range() -> None:
    # 90 degrees vertical on 480 rows: f = 240 / tan(45 deg) = 240.
    cam = PinholeCamera.from_fov(math.pi / 2, 641, 480)
    assert cam.fx == pytest.approx(240.0) and cam.fy == pytest.approx(240.0)
    assert (cam.cx, cam.cy, cam.width, cam.height) == (320.5, 240.0, 641, 480)
    assert PinholeCamera.from_fov(math.pi - 1e-6, 64, 48).fx > 0
    for fov in (math.pi, 4.0, 0.0, -0.1):
        with pytest.raises(VisionError, match="fov_y_rad"):
            PinholeCamera.from_fov(fov, 64, 48)
    for h in (0, True, 4.5, "48"):
        with pytest.raises(VisionError, match="height"):
            PinholeCamera.from_fov(1.0, 64, h)
    one = PinholeCamera.from_fov(math.pi / 2, 1, 1)  # a one-pixel image is fine
    assert (one.width, one.height, one.fy) == (1, 1, pytest.approx(0.5))


def test_projection_matrix_of_a_known_pose() -> None:
    # Camera at (1, 2, 3) in W, axes aligned with W: P = K [I | -(1, 2, 3)].
    P = CAM.projection_matrix(make_pose(np.eye(3), [1.0, 2.0, 3.0]))
    np.testing.assert_allclose(P, CAM.K @ np.hstack([np.eye(3), [[-1], [-2], [-3]]]), atol=1e-12)
    # Rotated a quarter turn about z (x_C = y_W): a point 1 m ahead and 1 m along +y_W sits
    # 1 m along +x_C -> u = cx + fx.
    X = make_pose(rotation_from_rpy([0.0, 0.0, math.pi / 2]), [0.0, 0.0, 0.0])
    h = CAM.projection_matrix(X) @ np.array([0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(h[:2] / h[2], [320.0 + 500.0, 240.0], atol=1e-9)


def test_project_divides_by_min_depth_behind_the_camera() -> None:
    uv, Z = CAM.project(np.array([[0.2, -0.1, -1.0], [0.2, -0.1, 0.5]]), min_depth=0.25)
    np.testing.assert_allclose(uv, [[320 + 500 * 0.2 / 0.25, 240 - 400 * 0.1 / 0.25],
                                    [320 + 500 * 0.2 / 0.5, 240 - 400 * 0.1 / 0.5]])
    np.testing.assert_array_equal(Z, [-1.0, 0.5])
    with pytest.raises(VisionError, match="min_depth"):
        CAM.project(np.zeros((1, 3)), min_depth=0.0)
    with np.errstate(over="ignore"), pytest.raises(NonFiniteInputError, match="p_CP"):
        CAM.project(np.array([[1e306, 0.0, 1.0]]))  # fx x / Z overflows
    # Z is a copy: changing it leaves the input alone.
    p = np.array([[0.0, 0.0, 2.0]])
    _, Z = CAM.project(p)
    Z[0] = 7.0
    assert p[0, 2] == 2.0


def test_project_world_uses_the_camera_pose() -> None:
    X_WC = make_pose(np.eye(3), [0.5, 0.0, -1.0])
    uv, Z = CAM.project_world(X_WC, np.array([[0.5, 0.4, 1.0]]))  # (0, 0.4, 2) in C
    np.testing.assert_allclose(uv, [[320.0, 240.0 + 400 * 0.2]])
    np.testing.assert_allclose(Z, [2.0])
    # Behind the camera (Z = -0.5): divided by min_depth = 0.5.
    uv, _ = CAM.project_world(X_WC, np.array([[0.6, 0.0, -1.5]]), min_depth=0.5)
    np.testing.assert_allclose(uv, [[320.0 + 500 * 0.1 / 0.5, 240.0]])
    # In front at 0.5 m with the default min_depth: divided by Z itself.
    uv, Z = CAM.project_world(X_WC, np.array([[0.6, 0.0, -0.5]]))
    np.testing.assert_allclose(uv, [[320.0 + 500 * 0.1 / 0.5, 240.0]])
    uv, Z = CAM.project_world(X_WC, np.array([[0.6, 0.0, -1.5]]))  # Z = 0.5 behind: 1e-6
    np.testing.assert_allclose(uv, [[320.0 + 500 * 0.1 / 1e-6, 240.0]])


def test_in_front_is_strict_and_checks_min_depth() -> None:
    Z = np.array([1e-6, 2e-6, 0.3, 0.30000001])
    np.testing.assert_array_equal(PinholeCamera.in_front(Z), [False, True, True, True])
    np.testing.assert_array_equal(CAM.in_front(Z, 0.3), [False, False, False, True])
    with pytest.raises(VisionError, match="min_depth"):
        CAM.in_front(Z, -1.0)


def test_in_view_is_half_open_with_margin() -> None:
    uv = np.array([[2.0, 2.0], [1.99, 100.0], [100.0, 1.99], [637.99, 100.0], [638.0, 100.0],
                   [100.0, 477.99], [100.0, 478.0]])
    np.testing.assert_array_equal(CAM.in_view(uv, 2.0),
                                  [True, False, False, True, False, True, False])
    # A negative margin widens the image.
    np.testing.assert_array_equal(CAM.in_view(np.array([[-1.0, -1.0], [641.0, 0.0]]), -2.0),
                                  [True, True])
    with pytest.raises(NonFiniteInputError, match="margin_px"):
        CAM.in_view(uv, math.inf)
    mask = CAM.visible(np.array([[10.0, 10.0], [10.0, 10.0], [1.0, 1.0]]),
                       np.array([1.0, 0.1, 1.0]), min_depth=0.5, margin_px=2.0)
    np.testing.assert_array_equal(mask, [True, False, False])


def test_to_normalized_and_to_pixels_by_hand() -> None:
    np.testing.assert_allclose(CAM.to_normalized(np.array([[820.0, 40.0]])), [[1.0, -0.5]])
    np.testing.assert_allclose(CAM.to_pixels(np.array([[1.0, -0.5]])), [[820.0, 40.0]])
    assert CAM.to_normalized(np.zeros((2, 3, 2))).shape == (2, 3, 2)
    # The unchecked per-frame form: the same hand values, bit for bit the checked ones.
    uv = np.array([[820.0, 40.0], [3.7, 471.2]])
    np.testing.assert_allclose(CAM.to_normalized_unchecked(uv[:1]), [[1.0, -0.5]])
    np.testing.assert_array_equal(CAM.to_normalized_unchecked(uv), CAM.to_normalized(uv))


def test_intrinsics_error_multiplies_each_parameter() -> None:
    cam = CAM.with_intrinsics_error(np.array([0.1, -0.2, 0.05, -0.5]))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((550.0, 320.0, 336.0, 120.0))
    assert (cam.width, cam.height) == (640, 480)
    assert CAM.scaled(err_cy=-0.5).cy == pytest.approx(120.0)
    assert CAM.scaled(err_fy=-0.2).fy == pytest.approx(320.0)
    assert CAM.scaled(err_cx=0.05).cx == pytest.approx(336.0)
    assert CAM.scaled() == CAM
    assert CAM.with_intrinsics_error([0.0, -0.999, 0.0, 0.0]).fy == pytest.approx(0.4)
    for frac in ([0.0, -1.0, 0.0, 0.0], [-1.5, 0.0, 0.0, 0.0], np.zeros(5), np.zeros((1, 4))):
        with pytest.raises(VisionError, match="frac"):
            CAM.with_intrinsics_error(frac)
    cam = CAM.with_intrinsics_error([0.0, 0.0, -3.0, -1.0])  # cx, cy may change sign or vanish
    assert (cam.cx, cam.cy) == pytest.approx((-640.0, 0.0))


def test_camera_methods_check_shapes_and_name_the_argument() -> None:
    nan2 = np.array([[np.nan, 0.0]])
    with pytest.raises(NonFiniteInputError, match=r"\bZ\b"):
        CAM.in_front(np.array([np.nan]))
    for f, name in ((CAM.in_view, "uv"), (CAM.to_normalized, "uv"), (CAM.to_pixels, "xy")):
        with pytest.raises(NonFiniteInputError, match=rf"\b{name}\b"):
            f(nan2)
        with pytest.raises(VisionError, match=rf"\b{name}\b"):
            f(np.zeros((2, 3)))
    with pytest.raises(VisionError, match="p_CP"):
        CAM.project(np.zeros((2, 2)))


# ----------------------------------------------------------------------------- _checks
def test_as_array_converts_and_checks_shape() -> None:
    a = as_array([[1, 2, 3]], "p", tail=(3,))
    assert a.dtype == np.float64 and a.shape == (1, 3)
    x = np.ones((2, 3))
    assert as_array(x, "p", tail=(3,)) is x  # float64 arrays are not copied
    assert as_array(np.ones(3, np.float32), "p").dtype == np.float64
    assert as_array(5, "s").shape == ()
    for bad, kw in ((np.ones((2, 2)), dict(tail=(3,))), (np.ones(3), dict(tail=(3, 3))),
                    (np.ones(3), dict(tail=(1, 3))), (np.ones((2, 3)), dict(min_ndim=3)),
                    (np.ones((1, 1, 3)), dict(max_ndim=2)), ("abc", {}), ([[1, 2], [3]], {})):
        with pytest.raises(VisionError, match="p"):
            as_array(bad, "p", **kw)
    assert as_array(np.ones((1, 1, 3)), "p", max_ndim=3, min_ndim=3).ndim == 3
    assert as_array(np.ones(3), "p", tail=()).shape == (3,)
    with pytest.raises(NonFiniteInputError, match=r"p: 2 non-finite value\(s\).*index \(1, 0\)"):
        as_array([[1.0, 2.0], [np.nan, np.inf]], "p")


def test_finite_checks() -> None:
    check_finite(np.ones(3), "a")
    with pytest.raises(NonFiniteInputError, match=r"a: 1 .*index \(2,\)"):
        check_finite(np.array([0.0, 1.0, -np.inf]), "a")
    x = np.ones(2)
    assert finite_result(x, "w") is x
    with pytest.raises(NonFiniteInputError, match="w"):
        finite_result(np.array([1.0, np.nan]), "w")
    assert check_finite_scalar("2.5", "s") == 2.5 and type(check_finite_scalar(3, "s")) is float
    with pytest.raises(VisionError, match="s"):
        check_finite_scalar(None, "s")
    with pytest.raises(NonFiniteInputError, match="s"):
        check_finite_scalar(math.nan, "s")


def test_positive_scalar_with_and_without_zero() -> None:
    assert check_positive_scalar(1e-300, "s") == 1e-300
    assert check_positive_scalar(0.0, "s", allow_zero=True) == 0.0
    for v, kw in ((0.0, {}), (-1e-300, {}), (-1.0, dict(allow_zero=True))):
        with pytest.raises(VisionError, match="s"):
            check_positive_scalar(v, "s", **kw)
    with pytest.raises(NonFiniteInputError):
        check_positive_scalar(math.inf, "s")


def test_homogeneous_appends_ones() -> None:
    np.testing.assert_array_equal(homogeneous(np.array([[1.0, 2.0], [3.0, 4.0]])),
                                  [[1, 2, 1], [3, 4, 1]])
    assert homogeneous(np.zeros((2, 3, 3))).shape == (2, 3, 4)
