"""The mark detector's parts (vision.mark_detection) one at a time, against references
computed here: colorsys for colours, hand-built conics and pixel blobs, closed-form ellipse
moments, and small hand-made images whose reasons are known by construction."""

from __future__ import annotations

import colorsys
import math

import numpy as np
import pytest
from test_mark_detection import ray_cast

from vision.camera import PinholeCamera
from vision.mark_detection import (
    MARK_HUES_DEG,
    DetectorParams,
    Reason,
    _bilinear,
    _blob_moments,
    _main_blob,
    _silhouette_touches_border,
    angular_radius,
    apply_image_faults,
    classify_pixels,
    cone_axis_center,
    conic_area,
    conic_center,
    detect_marks,
    hue_rgb,
    level_set_center,
    luma,
    mark_colors,
    moments_conic,
    pixel_conic,
    sphere_cone,
)

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
SMALL = PinholeCamera(100.0, 100.0, 32.0, 24.0, 64, 48)


def ellipse_conic(center, a, b, theta=0.0):
    """Conic (3x3) of the ellipse with semi-axes a (along angle theta) and b about center."""
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    A = R @ np.diag([1 / a**2, 1 / b**2]) @ R.T
    x0 = np.asarray(center, float)
    C = np.zeros((3, 3))
    C[:2, :2] = A
    C[:2, 2] = C[2, :2] = -A @ x0
    C[2, 2] = x0 @ A @ x0 - 1.0
    return C


# ----------------------------------------------------------------------------- colours
@pytest.mark.parametrize("hue", [0.0, 20.0, 45.0, 60.0, 100.0, 135.0, 180.0, 200.0, 270.0,
                                 300.0, 315.0, 350.0, 360.0, 405.0, -45.0])
def test_hue_rgb_matches_colorsys(hue: float) -> None:
    expected = 0.8 * np.array(colorsys.hsv_to_rgb((hue % 360.0) / 360.0, 1.0, 1.0))
    np.testing.assert_allclose(hue_rgb(hue), expected, atol=1e-12)
    np.testing.assert_allclose(hue_rgb(hue, 0.5), expected / 0.8 * 0.5, atol=1e-12)


def test_hue_rgb_just_below_zero_wraps_to_red() -> None:
    # -1e-14 % 360 rounds to 360.0, i.e. sector 6 = sector 0: red.
    np.testing.assert_allclose(hue_rgb(-1e-14), [0.8, 0.0, 0.0], atol=1e-12)


def test_mark_colors_are_the_hues_45_degrees_apart_opaque_at_one_luma() -> None:
    cols = mark_colors()  # all 8 by default
    assert cols.shape == (8, 4)
    np.testing.assert_array_equal(cols[:, 3], 1.0)
    for k in range(8):
        # Hue k x 45 deg, fully saturated, scaled to luma 0.26 (Rec. 601 weights, as VTK's
        # FXAA pass computes luma): red (0.26 / 0.299, 0, 0), azure (0, 0.25, 1) x 0.26 /
        # 0.26125.
        pure = np.array(colorsys.hsv_to_rgb(k * 45.0 / 360.0, 1.0, 1.0))
        expected = pure * 0.26 / (0.299 * pure[0] + 0.587 * pure[1] + 0.114 * pure[2])
        np.testing.assert_allclose(cols[k, :3], expected, atol=1e-12)
        np.testing.assert_allclose(luma(cols[k, :3]), 0.26, atol=1e-12)
    np.testing.assert_allclose(cols[0, :3], [0.26 / 0.299, 0.0, 0.0], atol=1e-12)
    assert cols[:, :3].max() <= 1.0  # every paint a real colour (azure is the brightest)
    assert mark_colors(1).shape == (1, 4)
    np.testing.assert_array_equal(mark_colors(3), cols[:3])
    for n in (0, 9):
        with pytest.raises(ValueError):
            mark_colors(n)


# ----------------------------------------------------------------------------- params
GOOD_EDGES = dict(hue_tolerance_deg=22.5, min_value=0.01, mark_radius_m=1e-6, min_saturation=0.0,
                  min_area_px=5, border_margin_px=0.0, min_fill=1.0, occluder_tolerance_m=0.0)


@pytest.mark.parametrize("name,value", [*GOOD_EDGES.items(), ("hue_tolerance_deg", 0.5),
                                        ("min_value", 0.99), ("min_saturation", 0.99)])
def test_detector_params_accept_their_range_edges(name: str, value: float) -> None:
    assert getattr(DetectorParams(**{name: value}), name) == value


@pytest.mark.parametrize("name,value", [
    ("mark_radius_m", 0.0), ("mark_radius_m", math.inf), ("hue_tolerance_deg", 0.0),
    ("hue_tolerance_deg", 22.6), ("min_saturation", 1.0), ("min_saturation", -0.1),
    ("min_value", 0.0), ("min_value", 1.0), ("min_area_px", 4), ("border_margin_px", -0.1),
    ("border_margin_px", math.inf), ("min_fill", 0.0), ("min_fill", 1.01),
    ("occluder_tolerance_m", -1e-6), ("occluder_tolerance_m", math.inf),
    ("min_saturation", math.nan)])
def test_detector_params_reject_out_of_range(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        DetectorParams(**{name: value})


# ----------------------------------------------------------------------------- conics
def test_sphere_cone_vanishes_on_tangent_rays_and_is_positive_inside() -> None:
    c = np.array([0.1, -0.05, 0.5])
    r = 0.03
    Q = sphere_cone(c, r)
    # A tangent ray makes the angle asin(r / |c|) with c: rotate c's direction by it.
    u = c / np.linalg.norm(c)
    perp = np.cross(u, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    a = math.asin(r / np.linalg.norm(c))
    for phi in np.linspace(0, 2 * np.pi, 7):
        p = math.cos(phi) * perp + math.sin(phi) * np.cross(u, perp)
        m = math.cos(a) * u + math.sin(a) * p
        assert m @ Q @ m == pytest.approx(0.0, abs=1e-14)
    assert u @ Q @ u == pytest.approx(r**2)  # m = u: (u.c)^2 - |c|^2 + r^2 = r^2
    np.testing.assert_allclose(Q, Q.T)


def test_pixel_conic_evaluates_the_cone_on_back_projected_pixels() -> None:
    Q = sphere_cone(np.array([0.02, 0.01, 0.4]), 0.01)
    C = pixel_conic(CAM, Q)
    for u, v in [(300.0, 200.0), (350.0, 260.0), (10.0, 470.0)]:
        m = np.array([(u - 320.0) / 800.0, (v - 240.0) / 800.0, 1.0])  # K^-1 (u, v, 1)
        x = np.array([u, v, 1.0])
        assert x @ C @ x == pytest.approx(m @ Q @ m, rel=1e-9, abs=1e-18)


def test_conic_center_and_area_of_a_rotated_ellipse() -> None:
    C = ellipse_conic((12.0, -3.0), 5.0, 2.0, 0.4)
    np.testing.assert_allclose(conic_center(C), [12.0, -3.0], atol=1e-12)
    assert conic_area(C) == pytest.approx(math.pi * 10.0, rel=1e-12)
    assert conic_area(-3.0 * C) == pytest.approx(math.pi * 10.0, rel=1e-12)  # scale, sign


def test_conic_area_is_zero_for_empty_and_hyperbolic_conics() -> None:
    empty = np.diag([1.0, 1.0, 1.0])  # u^2 + v^2 + 1 = 0: no real point
    assert conic_area(empty) == 0.0
    hyperbola = np.diag([1.0, -1.0, -1.0])  # u^2 - v^2 = 1
    assert conic_area(hyperbola) == 0.0
    assert conic_area(-hyperbola) == 0.0


def test_conic_area_matches_supersampled_count() -> None:
    # Independent of the formula: count grid points inside x^T C x < 0.
    C = ellipse_conic((0.0, 0.0), 3.0, 1.5, 1.1)
    g = np.linspace(-4, 4, 801)
    uu, vv = np.meshgrid(g, g)
    X = np.stack([uu, vv, np.ones_like(uu)], -1)
    inside = np.einsum("...i,ij,...j->...", X, C, X) < 0
    area = inside.sum() * (g[1] - g[0]) ** 2
    assert conic_area(C) == pytest.approx(area, rel=5e-3)  # grid step 0.01 on a 3 x 1.5 ellipse


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("c", [[0.1, -0.08, 0.4], [-0.2, 0.15, 0.5], [0.0, 0.0, 0.3],
                               [0.3, 0.25, 0.35]])
def test_cone_axis_center_is_the_projection_for_either_sign(sign, c) -> None:
    c = np.array(c)
    for r in (0.005, 0.05):
        C = sign * pixel_conic(CAM, sphere_cone(c, r))
        expected = [800.0 * c[0] / c[2] + 320.0, 800.0 * c[1] / c[2] + 240.0]
        np.testing.assert_allclose(cone_axis_center(CAM, C), expected, atol=1e-8)


def test_cone_axis_center_with_the_odd_eigenvalue_largest_or_smallest() -> None:
    # A circular cone about the optical axis: diag(-1, -1, t^2) (odd eigenvalue positive,
    # largest) and its negative (odd eigenvalue smallest); about the tilted axis a too.
    K = CAM.K
    Ki = np.linalg.inv(K)
    for Q in (np.diag([-1.0, -1.0, 0.04]), np.diag([1.0, 1.0, -0.04])):
        C = Ki.T @ Q @ Ki
        np.testing.assert_allclose(cone_axis_center(CAM, C), [320.0, 240.0], atol=1e-9)
    a = np.array([0.3, -0.2, 1.0])
    a /= np.linalg.norm(a)
    for sign in (1.0, -1.0):
        Q = sign * (np.outer(a, a) - 0.99 * np.eye(3))  # cos^2 of half-angle 0.99
        C = Ki.T @ Q @ Ki
        np.testing.assert_allclose(cone_axis_center(CAM, C),
                                   [800.0 * 0.3 + 320.0, 800.0 * -0.2 + 240.0], atol=1e-8)


def test_cone_axis_center_rejects_definite_and_sideways_cones() -> None:
    Ki = CAM.K_inv
    with pytest.raises(ValueError, match="real cone"):
        cone_axis_center(CAM, Ki.T @ np.eye(3) @ Ki)
    with pytest.raises(ValueError, match="real cone"):
        cone_axis_center(CAM, -(Ki.T @ np.diag([1.0, 2.0, 3.0]) @ Ki))
    side = np.array([1.0, 0.0, 0.0])  # axis along x: parallel to the image plane
    with pytest.raises(ValueError, match="parallel"):
        cone_axis_center(CAM, Ki.T @ (np.outer(side, side) - 0.5 * np.eye(3)) @ Ki)


def test_moments_conic_of_a_filled_ellipse_is_the_ellipse() -> None:
    # A filled ellipse with semi-axes a, b has covariance R diag(a^2, b^2) R^T / 4.
    a, b, th = 6.0, 2.5, 0.7
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    cov = R @ np.diag([a * a, b * b]) @ R.T / 4.0
    C = moments_conic(np.array([40.0, 30.0]), cov)
    np.testing.assert_allclose(C, ellipse_conic((40.0, 30.0), a, b, th), atol=1e-12)


# ----------------------------------------------------------------------------- pixels
def one_pixel_image(rgb_values):
    img = np.zeros((1, len(rgb_values), 3), np.uint8)
    img[0] = rgb_values
    return img


@pytest.mark.parametrize("tol", [15.0, 22.5])
def test_classify_pixels_hue_and_value_match_colorsys(tol: float) -> None:
    rng = np.random.default_rng(0)
    pix = rng.integers(0, 256, size=(400, 3)).astype(np.uint8)
    p = DetectorParams(hue_tolerance_deg=tol)
    rows, cols, k, v = classify_pixels(one_pixel_image(pix), p)
    got = dict(zip(cols.tolist(), zip(k.tolist(), v.tolist(), strict=True), strict=True))
    for j, px in enumerate(pix):
        h, s, val = colorsys.rgb_to_hsv(*(px / 255.0))
        hue = h * 360.0
        kk = int(round(hue / 45.0)) % 8
        off = abs((hue - 45.0 * kk + 180.0) % 360.0 - 180.0)
        want = val >= p.min_value and s >= p.min_saturation and off <= p.hue_tolerance_deg
        if abs(off - p.hue_tolerance_deg) < 1e-9 or abs(s - p.min_saturation) < 1e-9:
            continue  # on the boundary: rounding decides
        assert (j in got) == want, (px, hue, s, val)
        if want:
            assert got[j] == (kk, float(px.max()))
    assert np.all(rows == 0)


def test_classify_pixels_thresholds_at_their_edges() -> None:
    p = DetectorParams(min_value=0.2, min_saturation=0.5, hue_tolerance_deg=10.0)
    # value: ceil(0.2 * 255) = 51 is the least kept max channel.
    pix = [(51, 0, 0), (50, 0, 0),
           (200, 100, 100), (200, 101, 101),  # saturation 0.5 kept, 0.495 not
           # hue 60 g / r deg: 9.9 (kept), 12 (dropped), 35.1 (mark 1 at 45, 9.9 off: kept)
           (200, 33, 0), (200, 40, 0), (200, 117, 0)]
    rows, cols, k, v = classify_pixels(one_pixel_image(pix), p)
    assert cols.tolist() == [0, 2, 4, 6]
    assert k.tolist() == [0, 0, 0, 1]
    assert v.tolist() == [51.0, 200.0, 200.0, 200.0]


def test_classify_pixels_keeps_hues_exactly_at_the_tolerance() -> None:
    # Hue 60 (g - b) / chroma: (200, 50, 0) is 15 deg, (200, 0, 50) is 345 deg = -15 deg,
    # both exactly the default tolerance off red: kept (within, inclusive); 16 deg is not.
    pix = [(200, 50, 0), (200, 0, 50), (240, 64, 0)]
    _, cols, k, _ = classify_pixels(one_pixel_image(pix), DetectorParams())
    assert cols.tolist() == [0, 1] and k.tolist() == [0, 0]


def test_classify_pixels_hue_branches_and_mark_count() -> None:
    # One pure hue per mark: max in r, g, b in turn (all three hue formulas).
    pix = [tuple(int(round(255 * c)) for c in hue_rgb(h, 1.0)) for h in MARK_HUES_DEG]
    rows, cols, k, v = classify_pixels(one_pixel_image(pix), DetectorParams())
    assert k.tolist() == list(range(8)) and cols.tolist() == list(range(8))
    rows, cols, k, v = classify_pixels(one_pixel_image(pix), DetectorParams(), n_marks=3)
    assert k.tolist() == [0, 1, 2]
    # rgba input: the alpha channel is ignored.
    rgba = np.concatenate([one_pixel_image(pix), np.zeros((1, 8, 1), np.uint8)], -1)
    assert classify_pixels(rgba, DetectorParams())[2].tolist() == list(range(8))


def test_classify_pixels_drops_grey_and_low_saturation_prescreen() -> None:
    # (200, 160, 160): chroma 40 < 200 >> 2 = 50 -> out already in the integer pre-screen.
    pix = [(200, 160, 160), (128, 128, 128), (255, 0, 0)]
    _, cols, _, _ = classify_pixels(one_pixel_image(pix), DetectorParams(min_saturation=0.0))
    assert cols.tolist() == [2]


def test_blob_moments_of_a_rectangle_are_exact() -> None:
    # Pixels rows 2..4, cols 10..13: the region [10, 14) x [2, 5); centroid (12, 3.5),
    # variances 4^2 / 12 and 3^2 / 12, no covariance.
    rr, cc = np.mgrid[2:5, 10:14]
    c, cov = _blob_moments(rr.ravel(), cc.ravel())
    np.testing.assert_allclose(c, [12.0, 3.5])
    np.testing.assert_allclose(cov, [[16 / 12, 0], [0, 9 / 12]], atol=1e-14)


def test_level_set_center_without_correction_is_area_weighted_centroids() -> None:
    # A 6x6 block at cols 0..5, rows 0..5; values: 100 on the block, 200 on its 2x2 core
    # (rows 3..4, cols 3..4). Level 0 takes all 36 px (centroid (3, 3)), level 0.6 takes the
    # core's 4 px (centroid (4, 4)); with min_area 4: (36 (3,3) + 4 (4,4)) / 40.
    rr, cc = (a.ravel() for a in np.mgrid[0:6, 0:6])
    vals = np.where((rr >= 3) & (rr <= 4) & (cc >= 3) & (cc <= 4), 200.0, 100.0)
    got = level_set_center(SMALL, rr, cc, vals, (0.0, 0.6), 4, cone_correction=False)
    np.testing.assert_allclose(got, (36 * np.array([3.0, 3.0]) + 4 * np.array([4.0, 4.0])) / 40)
    # min_area 5: the core is too small after a level was taken -> level 0 only.
    got = level_set_center(SMALL, rr, cc, vals, (0.0, 0.6), 5, cone_correction=False)
    np.testing.assert_allclose(got, [3.0, 3.0])
    # The first level counts even when below min_area (nothing taken yet).
    got = level_set_center(SMALL, rr, cc, vals, (0.6,), 50, cone_correction=False)
    np.testing.assert_allclose(got, [4.0, 4.0])
    with pytest.raises(ValueError, match="no level"):
        level_set_center(SMALL, rr, cc, vals, (), 5)


def test_level_set_center_stops_at_the_first_too_small_level_after_one_was_taken() -> None:
    # Peak 200 at pixel (0, 0), 150 at (0, 1) and (1, 0), 50 on the rest of a 4x4 block.
    # Level 0.99 takes the peak pixel alone (1 px, allowed: nothing taken yet); level 0.5 has
    # 3 px < min_area 5: stop. The centre is the peak pixel's, (0.5, 0.5).
    rr, cc = (a.ravel() for a in np.mgrid[0:4, 0:4])
    vals = np.full(16, 50.0)
    vals[(rr == 0) & (cc == 0)] = 200.0
    vals[((rr == 0) & (cc == 1)) | ((rr == 1) & (cc == 0))] = 150.0
    got = level_set_center(SMALL, rr, cc, vals, (0.99, 0.5), 5, cone_correction=False)
    np.testing.assert_allclose(got, [0.5, 0.5])


def test_level_set_center_corrects_the_perspective_bias_by_default() -> None:
    # A 2.5 cm ball near the image corner (bias r^2/Z^2 rho (1 + rho^2) f = 0.9 px): the
    # default (cone-corrected) centre is the projection of the ball's centre; the plain
    # centroid is off by the bias.
    c = np.array([0.12, 0.09, 0.45])
    rgb, _ = ray_cast(c[None], np.array([[0.8, 0.0, 0.0]]), camera=CAM, radius=0.025)
    rows, cols, _, vals = classify_pixels(rgb, DetectorParams(), 1)
    proj = [800.0 * c[0] / c[2] + 320.0, 800.0 * c[1] / c[2] + 240.0]
    levels = DetectorParams().levels
    corrected = level_set_center(CAM, rows, cols, vals, levels, 20)
    plain = level_set_center(CAM, rows, cols, vals, levels, 20, cone_correction=False)
    assert np.linalg.norm(corrected - proj) < 0.1
    assert np.linalg.norm(plain - proj) > 0.5


def test_level_set_center_with_correction_on_a_disc_at_the_principal_point() -> None:
    # A pixel disc centred on the principal point is symmetric: the cone axis is there too.
    rr, cc = np.mgrid[0:48, 0:64]
    d2 = (cc + 0.5 - 32.0) ** 2 + (rr + 0.5 - 24.0) ** 2
    sel = d2 < 36.0
    vals = 255.0 * (1.0 - d2[sel] / 40.0)
    got = level_set_center(SMALL, rr[sel], cc[sel], vals, (0.0, 0.5), 5)
    np.testing.assert_allclose(got, [32.0, 24.0], atol=1e-9)


def test_bilinear_matches_hand_interpolation_and_clamps_at_edges() -> None:
    img = np.arange(12.0).reshape(3, 4) ** 1.5  # nonlinear so interpolation is visible
    # Pixel centres at +0.5: uv (1.5, 0.5) is exactly img[0, 1].
    assert _bilinear(img, np.array([1.5, 0.5])) == pytest.approx(img[0, 1])
    # Halfway between the four centres of rows 1..2, cols 2..3.
    assert _bilinear(img, np.array([3.0, 2.0])) == pytest.approx(img[1:3, 2:4].mean())
    # u = 1.75 (fx = 0.25 between cols 1, 2), v = 1.0 (fy = 0.5 between rows 0, 1).
    top = 0.75 * img[0, 1] + 0.25 * img[0, 2]
    bot = 0.75 * img[1, 1] + 0.25 * img[1, 2]
    assert _bilinear(img, np.array([1.75, 1.0])) == pytest.approx(0.5 * top + 0.5 * bot)
    # Beyond the last centre: linear extrapolation from the last 2x2 cell (clamped index).
    x = 3.9 - 0.5 - 2  # fx = 1.4 from col 2
    expected = (1 - x) * img[2, 2] + x * img[2, 3]
    assert _bilinear(img, np.array([3.9, 2.5])) == pytest.approx(expected)
    # Before the first: from the first cell (j0 = 0), fx = -0.3; likewise above (i0 = 0).
    assert _bilinear(img, np.array([0.2, 0.5])) == pytest.approx(1.3 * img[0, 0] - 0.3 * img[0, 1])
    assert _bilinear(img, np.array([0.5, 0.2])) == pytest.approx(1.3 * img[0, 0] - 0.3 * img[1, 0])
    # Below the last row centre: from the last cell (i0 = H - 2), fy = 1.2.
    assert _bilinear(img, np.array([0.5, 2.7])) == pytest.approx(-0.2 * img[1, 0] + 1.2 * img[2, 0])


@pytest.mark.parametrize("margin", [0.0, 2.0])
def test_silhouette_border_test_against_circle_extents(margin: float) -> None:
    W, H = 64, 48
    r = 5.0

    def touches(u, v):
        return _silhouette_touches_border(ellipse_conic((u, v), r, r), W, H, margin)

    e = 0.01
    assert not touches(32.0, 24.0)
    # Left, right, top, bottom: just inside vs. just across margin.
    assert not touches(margin + r + e, 24.0) and touches(margin + r - e, 24.0)
    assert not touches(W - margin - r - e, 24.0) and touches(W - margin - r + e, 24.0)
    assert not touches(32.0, margin + r + e) and touches(32.0, margin + r - e)
    assert not touches(32.0, H - margin - r - e) and touches(32.0, H - margin - r + e)
    # The sign of the conic does not matter; an elongated ellipse uses its u, v extents.
    assert touches(margin + r - e, 24.0) == _silhouette_touches_border(
        -ellipse_conic((margin + r - e, 24.0), r, r), W, H, margin)
    el = ellipse_conic((32.0, 24.0), 25.0, 2.0, math.pi / 2)  # long along v: half extent 25
    assert _silhouette_touches_border(el, W, H, margin)
    assert not _silhouette_touches_border(ellipse_conic((32.0, 24.0), 25.0, 2.0), W, H, margin)
    assert _silhouette_touches_border(np.diag([1.0, 1.0, 1.0]), W, H, margin)  # empty


def circle(u: int, v: int, r: int) -> np.ndarray:
    """(x - u)^2 + (y - v)^2 = r^2 with A = I: every quantity exact in floating point."""
    return np.array([[1.0, 0.0, -u], [0.0, 1.0, -v], [-u, -v, u * u + v * v - r * r]])


def test_silhouette_exactly_at_the_margin_does_not_touch() -> None:
    # Extents exactly margin (2) from each border: not touching (strict); 1 px further: touching.
    W, H, m, r = 64, 48, 2.0, 5
    for u, v in ((7, 24), (57, 24), (32, 7), (32, 41)):
        assert not _silhouette_touches_border(circle(u, v, r), W, H, m), (u, v)
    for u, v in ((6, 24), (58, 24), (32, 6), (32, 42)):
        assert _silhouette_touches_border(circle(u, v, r), W, H, m), (u, v)
    # A point ellipse (k = 0) in the middle of the image is no silhouette: treated as touching.
    assert _silhouette_touches_border(circle(32, 24, 0), W, H, m)


# ----------------------------------------------------------------------------- images
def disc_image(cam, centres, hues, radius_px=6.0, value=200):
    """rgb of flat-shaded pixel discs (pixel centre within radius_px of a centre)."""
    rr, cc = np.mgrid[0:cam.height, 0:cam.width]
    img = np.zeros((cam.height, cam.width, 3), np.uint8)
    for (u, v), h in zip(centres, hues, strict=True):
        m = (cc + 0.5 - u) ** 2 + (rr + 0.5 - v) ** 2 < radius_px**2
        img[m] = np.rint(255 * hue_rgb(h, value / 255.0)).astype(np.uint8)
    return img


def test_detect_marks_without_depth_reports_visible_discs_at_their_centres() -> None:
    # Flat discs centred on pixel corners: symmetric, so both centroid and cone axis are at
    # the centre to within the cone correction of a disc off-axis (< 0.05 px here).
    rgb = disc_image(SMALL, [(20.0, 20.0), (44.0, 28.0)], [0.0, 90.0])
    det = detect_marks(rgb, None, SMALL, DetectorParams(cone_correction=False), n_marks=3)
    assert det.reason.tolist() == [Reason.VISIBLE, Reason.MISSING, Reason.VISIBLE]
    np.testing.assert_allclose(det.uv, [[20.0, 20.0], [0.0, 0.0], [44.0, 28.0]], atol=1e-12)
    assert det.visible.tolist() == [True, False, True]
    assert det.area[0] == det.area[2] > 100 and det.area[1] == 0
    # Without depth, the distance of a ball of the default radius (2.5 mm) whose first level
    # contour (grey 5.5 of a flat 200: half a level below ceil(0.023 * 255) = 6, the default
    # min_value) is this disc: Z ~ r f k / rho, rho = sqrt(area / pi) px,
    # k = sqrt(1 - (5.5 / 200)^2) (the contour's size against the silhouette's).
    k = math.sqrt(1.0 - (5.5 / 200.0) ** 2)
    Z = 0.0025 * 100.0 * k / math.sqrt(det.area[0] / math.pi)
    np.testing.assert_allclose(det.depth[[0, 2]], Z, rtol=6e-3)
    assert det.depth[1] == 0.0


def _tan2_of_contour(s: float, grey: float, peak: float) -> float:
    """tan^2 of the half-angle of the contour at `grey` of a ball of angular radius asin(s)
    shaded peak cos(incidence): sin(beta) = s sqrt(1 - (grey / peak)^2)."""
    sin2 = s * s * (1.0 - (grey / peak) ** 2)
    return sin2 / (1.0 - sin2)


@pytest.mark.parametrize("s, peak", [(0.02, 204.0), (0.006, 102.0), (0.05, 60.0)])
def test_angular_radius_inverts_the_lambert_contour_of_the_first_level(s, peak) -> None:
    # The first level's contour lies half a grey level below ceil(0.023 * 255) = 6 (the
    # default min_value; the default levels start at 0), or ceil(0.15 * 255) = 39.
    got, k = angular_radius(_tan2_of_contour(s, 5.5, peak), peak, DetectorParams())
    assert got == pytest.approx(s, rel=1e-12)
    assert k == pytest.approx(math.sqrt(1.0 - (5.5 / peak) ** 2), rel=1e-12)
    got, k = angular_radius(_tan2_of_contour(s, 38.5, peak), peak,
                            DetectorParams(min_value=0.15))
    assert got == pytest.approx(s, rel=1e-12)
    assert k == pytest.approx(math.sqrt(1.0 - (38.5 / peak) ** 2), rel=1e-12)
    # A first level at half the peak: the larger of its bound and 39, less half a grey level.
    grey = max(math.ceil(0.5 * peak), 39) - 0.5
    got, _ = angular_radius(_tan2_of_contour(s, grey, peak), peak,
                            DetectorParams(levels=(0.5, 0.7), min_value=0.15))
    assert got == pytest.approx(s, rel=1e-12)


def sphere_image(centre, radius=0.08, hue=0.0, cam=SMALL):
    """Ray-cast rgb (Lambert, light at the camera) and depth of one sphere (test_mark_detection's
    reference renderer on the small camera)."""
    return ray_cast(np.array([centre]), hue_rgb(hue)[None], camera=cam, radius=radius)


# Off the optical axis the 8 px sphere's centre is recovered to ~0.03 px, and the steep depth
# at its rim then differs from the predicted sphere's by more than the default 1 mm: these
# tests of other checks use a 5 mm occluder tolerance.
LOOSE = DetectorParams(mark_radius_m=0.08, occluder_tolerance_m=5e-3)


def test_detect_marks_refuses_images_that_are_not_rgb_or_rgba_uint8() -> None:
    rgb = disc_image(SMALL, [(20.0, 20.0)], [0.0])
    for bad in (rgb[..., 0], np.zeros((48, 64, 5), np.uint8), np.zeros((48, 64, 2), np.uint8),
                rgb.astype(np.uint16)):
        with pytest.raises(ValueError, match="rgb"):
            detect_marks(bad, None, SMALL)
    det = detect_marks(rgb, None, SMALL)
    assert det.area.dtype.kind == "i" and det.reason.dtype.kind == "i"  # pixel counts, codes


def test_detect_marks_accepts_rgba_and_depth_with_a_channel_axis() -> None:
    c = np.array([-0.1, -0.04, 1.0])
    rgb, depth = sphere_image(c, hue=45.0)
    rgba = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], -1)
    det = detect_marks(rgba, depth[..., None], SMALL, LOOSE, n_marks=2)
    assert det.reason.tolist() == [Reason.MISSING, Reason.VISIBLE]
    np.testing.assert_allclose(det.uv[1], [22.0, 20.0], atol=0.1)  # 100 c / z + (32, 24)
    # Centre depth from the bilinear front depth: off by the surface's curvature over a
    # pixel (~rho^2 / 2r = 1.6e-4 m for rho = 5 mm) at most.
    assert det.depth[1] == pytest.approx(1.0, abs=5e-4)


def test_detect_marks_reasons_on_ray_cast_spheres() -> None:
    c = np.array([0.0, 0.0, 1.0])
    p = DetectorParams(mark_radius_m=0.08)
    rgb, depth = sphere_image(c)
    assert detect_marks(rgb, depth, SMALL, p, 1).reason[0] == Reason.VISIBLE
    # NaN depth under the centre -> NO_DEPTH.
    d = depth.copy()
    d[20:28, 28:36] = np.nan
    assert detect_marks(rgb, d, SMALL, p, 1).reason[0] == Reason.NO_DEPTH
    # Something nearer than the sphere's surface inside its silhouette -> OCCLUDED; a nearer
    # pixel outside it, or one only 0.5 mm nearer (under the 1 mm tolerance), does not matter.
    for ij, dz, want in (((24, 37), -0.05, Reason.OCCLUDED), ((24, 37), -5e-4, Reason.VISIBLE),
                         ((45, 60), -0.5, Reason.VISIBLE)):
        d = depth.copy()
        d[ij] = (d[ij] if np.isfinite(d[ij]) else 2.0) + dz
        assert detect_marks(rgb, d, SMALL, p, 1).reason[0] == want, ij
    # With zero tolerance that 0.5 mm is an occluder.
    d = depth.copy()
    d[24, 37] -= 5e-4
    assert detect_marks(rgb, d, SMALL, DetectorParams(mark_radius_m=0.08,
                                                      occluder_tolerance_m=0.0),
                        1).reason[0] == Reason.OCCLUDED
    # Area (~200 px) below min_area_px -> TOO_SMALL.
    assert detect_marks(rgb, depth, SMALL, DetectorParams(mark_radius_m=0.08, min_area_px=400),
                        1).reason[0] == Reason.TOO_SMALL
    # Only the inner disc of 0.6 the silhouette's radius coloured (depth still the sphere):
    # fill 0.36 -> OCCLUDED with min_fill 0.5, VISIBLE with min_fill 0.3.
    rr, cc = np.mgrid[0:48, 0:64]
    ring = (cc + 0.5 - 32.0) ** 2 + (rr + 0.5 - 24.0) ** 2 > (0.6 * 8.0) ** 2
    inner = rgb.copy()
    inner[ring] = 0
    assert detect_marks(inner, depth, SMALL, p, 1).reason[0] == Reason.OCCLUDED
    assert detect_marks(inner, depth, SMALL, DetectorParams(mark_radius_m=0.08, min_fill=0.3),
                        1).reason[0] == Reason.VISIBLE
    # A blob cut in two equal pieces by a dark column -> OCCLUDED.
    cut = rgb.copy()
    cut[:, 31:33] = 0
    assert detect_marks(cut, depth, SMALL, p, 1).reason[0] == Reason.OCCLUDED


@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_detect_marks_border_from_the_predicted_silhouette(side: str) -> None:
    # The silhouette's radius is 100 r / sqrt(z^2 - r^2) = 8.03 px; its centre 10 px from
    # an edge: inside with margin 1, across with margin 3 (10 - 8.03 < 3).
    u, v = {"left": (10.0, 24.0), "right": (54.0, 24.0), "top": (32.0, 10.0),
            "bottom": (32.0, 38.0)}[side]
    rgb, depth = sphere_image(np.array([(u - 32.0) / 100.0, (v - 24.0) / 100.0, 1.0]))
    for margin, want in ((1.0, Reason.VISIBLE), (3.0, Reason.BORDER)):
        p = DetectorParams(mark_radius_m=0.08, border_margin_px=margin,
                           occluder_tolerance_m=LOOSE.occluder_tolerance_m)
        assert detect_marks(rgb, depth, SMALL, p, 1).reason[0] == want, margin


def test_detect_marks_split_threshold_is_the_larger_of_quarter_min_area_and_5_percent() -> None:
    # A flat disc of radius 5 px (~80 px) and a separate square piece: with min_area 22 the
    # threshold is max(22 // 4, 0.05 x 80) = 5: a 5 px piece splits the blob, a 4 px one not.
    p = DetectorParams(min_area_px=22, cone_correction=False)
    base = disc_image(SMALL, [(20.0, 20.0)], [0.0], radius_px=5.0)
    col = base[20, 20]
    for n_px, want in ((4, Reason.VISIBLE), (5, Reason.OCCLUDED)):
        rgb = base.copy()
        rgb[40, 50:50 + n_px] = col
        det = detect_marks(rgb, None, SMALL, p, 1)
        assert det.reason[0] == want, n_px
        if want == Reason.VISIBLE:
            np.testing.assert_allclose(det.uv[0], [20.0, 20.0], atol=1e-12)
            assert det.area[0] == np.count_nonzero(base[..., 0])
    # A disc of radius 8 px (~200 px): now 5 % of the area (~10) is the larger threshold.
    big = disc_image(SMALL, [(20.0, 20.0)], [0.0], radius_px=8.0)
    area = np.count_nonzero(big[..., 0])
    for n_px, want in ((int(0.05 * area) - 1, Reason.VISIBLE), (int(0.05 * area) + 1,
                                                                Reason.OCCLUDED)):
        rgb = big.copy()
        rgb[40, 40:40 + n_px] = col
        assert detect_marks(rgb, None, SMALL, p, 1).reason[0] == want, n_px


def test_detect_marks_measures_the_largest_piece_not_the_first() -> None:
    # A 1 px speck above-left of the disc is labelled first; the disc is still the blob.
    base = disc_image(SMALL, [(20.0, 20.0)], [0.0], radius_px=5.0)
    rgb = base.copy()
    rgb[1, 1] = base[20, 20]
    det = detect_marks(rgb, None, SMALL, DetectorParams(cone_correction=False), 1)
    assert det.reason[0] == Reason.VISIBLE
    assert det.area[0] == np.count_nonzero(base[..., 0])
    np.testing.assert_allclose(det.uv[0], [20.0, 20.0], atol=1e-12)


def test_detect_marks_reports_a_blob_without_a_centre_estimate_as_not_visible() -> None:
    # No levels: level_set_center cannot estimate a centre -> OCCLUDED, not an exception.
    rgb = disc_image(SMALL, [(20.0, 20.0)], [0.0], radius_px=5.0)
    det = detect_marks(rgb, None, SMALL, DetectorParams(levels=()), 1)
    assert det.reason[0] == Reason.OCCLUDED and not det.visible[0]


def sphere_hits(c: np.ndarray, r: float, cam: PinholeCamera = SMALL) -> np.ndarray:
    """(rows, cols) of the pixels whose centre ray meets the sphere (c, r)."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    d = np.stack([(uu + 0.5 - cam.cx) / cam.fx, (vv + 0.5 - cam.cy) / cam.fy,
                  np.ones(uu.shape)], -1)
    disc = (d @ c) ** 2 - np.sum(d * d, -1) * (c @ c - r * r)
    return np.nonzero(disc > 0)


@pytest.mark.parametrize("r,centre,margin,inset", [
    (0.2, (0.0, 0.0), 1.0, 0.9),       # silhouette radius 20 px
    (0.024, (0.008, 0.0), 1.0, 0.99),  # 2.4 px, off a pixel centre (its rim pixels matter)
    (0.08, (-0.235, 0.0), 0.0, 0.9),   # 8 px reaching column 0 (margin 0)
    (0.08, (0.0, -0.155), 0.0, 0.9),   # 8 px reaching row 0 (margin 0)
])
def test_an_occluder_at_any_extreme_pixel_of_the_silhouette_is_found(r, centre, margin,
                                                                      inset) -> None:
    # Sphere at 1 m; one depth pixel 0.3 m nearer at each extreme hit pixel (top, bottom,
    # left, right, and the four diagonal extremes) in turn: always OCCLUDED.
    c = np.array([centre[0], centre[1], 1.0])
    rgb, depth = sphere_image(c, radius=r)
    p = DetectorParams(mark_radius_m=r, min_area_px=10, border_margin_px=margin,
                       occluder_tolerance_m=0.02)
    assert detect_marks(rgb, depth, SMALL, p, 1).reason[0] == Reason.VISIBLE
    rows, cols = sphere_hits(c, inset * r)  # inset: surely inside the predicted silhouette too
    picks = set()
    for key in (rows, -rows, cols, -cols, rows + cols, rows - cols, -rows + cols, -rows - cols):
        k = int(np.argmax(key))
        picks.add((int(rows[k]), int(cols[k])))
    for ij in sorted(picks):
        d = depth.copy()
        d[ij] = 0.7
        assert detect_marks(rgb, d, SMALL, p, 1).reason[0] == Reason.OCCLUDED, ij


def test_detect_marks_joins_pixels_touching_only_at_corners() -> None:
    # A 2x3 block meeting the disc only at a corner of its lowest-right pixel is part of the
    # blob under 8-connectivity: visible, area = disc + 6 (4-connectivity would make it a
    # separate 6 px piece and the mark occluded).
    base = disc_image(SMALL, [(20.0, 20.0)], [0.0], radius_px=5.0)
    rr, cc = np.nonzero(base[..., 0])
    k = int(np.argmax(rr + cc))
    r, c = int(rr[k]), int(cc[k])
    rgb = base.copy()
    rgb[r + 1:r + 3, c + 1:c + 4] = base[r, c]
    rows, cols, _, values = classify_pixels(rgb, DetectorParams(), 1)
    reason, *_, area = _main_blob(rows, cols, values, DetectorParams(min_area_px=22))
    assert reason == Reason.VISIBLE
    assert area == len(rr) + 6
    # (The blob is no ball's image: without a depth image the colour occluder test says so.)
    det = detect_marks(rgb, None, SMALL, DetectorParams(min_area_px=22, cone_correction=False), 1)
    assert det.reason[0] == Reason.OCCLUDED and det.area[0] == len(rr) + 6


def gaussian_nearest_1d(row: np.ndarray, sigma: float) -> np.ndarray:
    """1-D Gaussian blur with edge replication, written out (kernel radius round(4 sigma))."""
    rad = int(4.0 * sigma + 0.5)
    k = np.arange(-rad, rad + 1)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    g /= g.sum()
    n = len(row)
    return np.array([sum(g[i] * row[min(max(j - k[i], 0), n - 1)] for i in range(len(k)))
                     for j in range(n)])


@pytest.mark.parametrize("sigma", [0.8, 1.0, 1.5])
def test_apply_image_faults_blur_is_a_gaussian_with_edge_replication(sigma: float) -> None:
    # Columns vary, rows do not: the blur along v is the identity, along u the 1-D Gaussian.
    row = np.array([255, 0, 0, 200, 30, 30, 30, 90, 255, 255, 0, 10], float)
    img = np.repeat(np.repeat(row[None, :, None], 5, axis=0), 3, axis=2).astype(np.uint8)
    img[..., 1] = 255 - img[..., 1]  # channels differ: no mixing across them
    out = apply_image_faults(img, 0.0, sigma)
    ref = gaussian_nearest_1d(row, sigma)
    for i in range(5):
        np.testing.assert_allclose(out[i, :, 0], ref, atol=0.51)  # rounded to integers
        np.testing.assert_allclose(out[i, :, 2], ref, atol=0.51)
        np.testing.assert_allclose(out[i, :, 1], 255 - ref, atol=0.51)


def test_apply_image_faults_noise_is_zero_mean_and_clipped() -> None:
    grey = np.full((100, 100, 3), 128, np.uint8)
    n = apply_image_faults(grey, 4.0, 0.0, np.random.default_rng(1)).astype(float)
    # 30000 samples of std 4: the mean's standard error is 0.023; 0.1 is over 4 of them.
    assert abs(n.mean() - 128.0) < 0.1
    assert n.std() == pytest.approx(4.0, rel=0.05)
    bright = np.full((40, 40, 3), 250, np.uint8)
    b = apply_image_faults(bright, 20.0, 0.0, np.random.default_rng(2))
    # Above 255 is clipped to 255 (not wrapped around to small values).
    assert b.max() == 255 and b.min() > 150
    assert np.count_nonzero(b == 255) > 0.3 * b.size  # P(250 + N(0, 20) > 254.5) = 0.41


def test_apply_image_faults_drops_alpha_and_blurs_an_impulse_with_its_std() -> None:
    img = np.zeros((41, 41, 4), np.uint8)
    img[20, 20, :3] = 255
    img[..., 3] = 255
    out = apply_image_faults(img)
    assert out.shape == (41, 41, 3)
    np.testing.assert_array_equal(out, img[..., :3])
    # Impulse of 255 through a Gaussian of std 1.5: the peak is 255 / (2 pi 1.5^2) = 18.04.
    b = apply_image_faults(img, 0.0, 1.5)
    assert b.shape == (41, 41, 3)
    assert abs(int(b[20, 20, 0]) - 255 / (2 * math.pi * 1.5**2)) <= 1.0
    # Each channel blurred alone (no mixing across channels): the profile's std is 1.5.
    prof = b[20, :, 0].astype(float)
    x = np.arange(41) - 20.0
    assert math.sqrt((prof * x * x).sum() / prof.sum()) == pytest.approx(1.5, abs=0.1)
    np.testing.assert_array_equal(b[..., 0], b[..., 2])
    with pytest.raises(ValueError):
        apply_image_faults(img, 0.0, -1.0)
    with pytest.raises(ValueError):
        apply_image_faults(img, math.nan, 0.0)
    # Noise is clipped into [0, 255] and rounded.
    grey = np.full((20, 20, 3), 250, np.uint8)
    grey[:10] = 5
    n = apply_image_faults(grey, 20.0, 0.0, np.random.default_rng(0))
    assert n.dtype == np.uint8 and n.min() == 0 and n.max() == 255
    assert np.abs(n.astype(float) - grey).max() > 40  # noise std 20: 2 sigma is common
