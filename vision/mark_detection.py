"""Detect the target's 8 coloured spherical marks in a rendered colour + depth image.

Pure numpy + scipy.ndimage, no Drake. Pixel coordinates follow `vision.camera`: pixel
(row i, column j) covers [j, j+1) x [i, i+1), so its centre is (j + 0.5, i + 0.5) px.

Marks are spheres of known radius r, one hue each (`MARK_HUES_DEG`), lit by a point light
at the camera centre. Association is by colour: a pixel belongs to mark k when its hue is
within `hue_tolerance_deg` of mark k's hue and it is saturated and bright enough.

The image of a sphere is an ellipse whose centroid is NOT the projection of the sphere's
centre (the perspective bias, `sphere_image_center`: ~0.3 px for an 8 mm ball near the image
corner at 0.45 m, < 0.01 px for the 2.5 mm marks). Every brightness contour of a sphere lit
from the camera centre is the image of a circular cone about the ray to the sphere's centre,
so for each of several levels the detector fits that region's conic from its first and
second moments, lifts it to the cone in camera coordinates (K^T C K) and takes the cone's
axis: the eigenvector of the eigenvalue of odd sign. That is the projected centre, exact up
to pixel quantization for any level; the levels' estimates are averaged (`level_set_center`).

A mark is reported not visible (`Reason`) when it is missing, too small, cut by the image
border (its predicted silhouette), or occluded: its blob is split in pieces, or it fills
too little of its predicted silhouette, or some pixel whose ray meets the predicted sphere
sees something nearer than the sphere's surface. The predicted sphere comes from the
recovered centre, r, and the depth image: bilinearly sampled at the recovered centre it is
the sphere's front along the ray to its centre, so Z_centre = depth + r m_z (m the unit ray).

Without a depth image (depth None: the rendered loop when no law reads measured depth, so
the sensor renders colour only) the distance comes from the mark's known radius and the
angle its first level set subtends (`angular_radius`: 1.6-2 % mean, 5 % max error along the
case study), and the occluder test is by colour: every pixel 0.2 px inside the predicted
first contour must have the mark's colour (a ball's silhouette shows the ball or something
in front of it). Measured against the depth test on 5712 rendered mark views of unfaulted
images (case study, a turning target, random views; gl and vtk): no visible mark flagged,
0-3 of the 10-17 occluded ones per set called visible (centre errors <= 0.09 px, one 0.91 px
at half the light). Under blur the colour test misfires, so the loop renders depth whenever
image faults are on (docs/rendered_camera.md).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from vision.camera import PinholeCamera

# One hue per mark, 45 degrees apart.
MARK_HUES_DEG = np.arange(8) * 45.0
MARK_VALUE = 0.8  # hue_rgb's default value (the rendered camera's BRIGHT look, with faults)
# Luma as VTK's FXAA pass computes it (vtkFXAAFilterFS.glsl: Rec. 601 weights on RGB in [0, 1]).
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114])
# The marks' paint: every hue at this one luma, the most the bluest hues reach (azure, 225
# deg, is (0, 0.25, 1) at luma 0.261), so that one light renders all eight at the same luma
# and a dim one keeps the whole image below FXAA's contrast threshold (docs/rendered_camera.md).
MARK_LUMA = 0.26
EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


def hue_rgb(hue_deg: float, value: float = MARK_VALUE) -> np.ndarray:
    """The fully saturated colour (3,) in [0, 1] of hue `hue_deg` at HSV value `value`."""
    h = (hue_deg % 360.0) / 60.0
    x = 1.0 - abs(h % 2.0 - 1.0)
    table = [(1, x, 0), (x, 1, 0), (0, 1, x), (0, x, 1), (x, 0, 1), (1, 0, x)]
    return value * np.array(table[int(h) % 6], float)


def luma(rgb: np.ndarray) -> np.ndarray:
    """Luma (...,) of colours rgb (..., 3) in [0, 1], with FXAA's weights (LUMA_WEIGHTS)."""
    return np.asarray(rgb, float)[..., :3] @ LUMA_WEIGHTS


def mark_colors(n: int = 8) -> np.ndarray:
    """The perception colours (n, 4) RGBA of the n marks: hue MARK_HUES_DEG[k], fully
    saturated, scaled to luma MARK_LUMA (so the HSV value differs by hue: red 0.87, orange
    and chartreuse 0.35, azure 1.0)."""
    if not 1 <= n <= len(MARK_HUES_DEG):
        raise ValueError(f"mark_colors: at most {len(MARK_HUES_DEG)} distinguishable marks, "
                         f"got {n}")
    pure = np.array([hue_rgb(h, 1.0) for h in MARK_HUES_DEG[:n]])
    return np.hstack([pure * (MARK_LUMA / luma(pure))[:, None], np.ones((n, 1))])


class Reason(enum.IntEnum):
    """Why a mark is (not) visible; `MarkDetections.reason` holds one per mark."""

    VISIBLE = 0
    MISSING = 1  # no pixel of its colour
    TOO_SMALL = 2  # blob below min_area_px
    BORDER = 3  # predicted silhouette reaches the image border
    OCCLUDED = 4  # something nearer inside its silhouette, split blob, or too little filled
    NO_DEPTH = 5  # no finite depth on the blob


# The codes as plain ints for the array code (numpy compares an IntEnum member slowly).
_VISIBLE, _MISSING, _TOO_SMALL, _BORDER, _OCCLUDED, _NO_DEPTH = (int(r) for r in Reason)


@dataclass(frozen=True)
class DetectorParams:
    """Thresholds of `detect_marks`.

    mark_radius_m: sphere radius r (m). hue_tolerance_deg: half-width of a mark's hue bin.
    min_saturation, min_value: HSV thresholds in [0, 1]. min_area_px: smallest blob.
    border_margin_px: the predicted silhouette must stay this far inside the image.
    min_fill: smallest blob area / predicted silhouette area. occluder_tolerance_m: a pixel
    inside the silhouette nearer than Z_front - this is an occluder.
    """

    mark_radius_m: float = 0.0025
    hue_tolerance_deg: float = 15.0
    min_saturation: float = 0.5
    min_value: float = 0.023  # 6 grey levels: the rendered camera's DIM look (no faults)
    min_area_px: int = 20
    border_margin_px: float = 1.0
    min_fill: float = 0.5
    occluder_tolerance_m: float = 1e-3
    levels: tuple[float, ...] = (0.0, 0.3, 0.45, 0.6, 0.7)  # fractions of the blob's peak
    cone_correction: bool = True  # False: plain area centroids (biased; for comparison)

    def __post_init__(self) -> None:
        checks = {
            "mark_radius_m": self.mark_radius_m > 0,
            "hue_tolerance_deg": 0 < self.hue_tolerance_deg <= 22.5,
            "min_saturation": 0 <= self.min_saturation < 1,
            "min_value": 0 < self.min_value < 1,
            "min_area_px": self.min_area_px >= 5,
            "border_margin_px": self.border_margin_px >= 0,
            "min_fill": 0 < self.min_fill <= 1,
            "occluder_tolerance_m": self.occluder_tolerance_m >= 0,
        }
        for name, ok in checks.items():
            if not ok or not np.isfinite(getattr(self, name)):
                raise ValueError(f"DetectorParams.{name}: out of range, got {getattr(self, name)}")


@dataclass
class MarkDetections:
    """uv (N, 2) px, depth (N,) m of the mark centres, visible (N,) bool, reason (N,) Reason
    codes, area (N,) blob pixels. Not-visible marks have uv = 0 and depth = 0 (never NaN).
    searched_full (N,) bool: the mark needed a search of the whole frame."""

    uv: np.ndarray
    depth: np.ndarray
    visible: np.ndarray
    reason: np.ndarray
    area: np.ndarray
    searched_full: np.ndarray | None = None  # (N,) bool: found by a full-frame search


# ----------------------------------------------------------------------------- geometry
def sphere_cone(p_CS: np.ndarray, radius_m: float) -> np.ndarray:
    """The cone Q (3x3) of rays m tangent to a sphere (centre p_CS (3,) m, radius r) from the
    camera centre: m^T Q m = 0 with Q = c c^T - (|c|^2 - r^2) I, inside where m^T Q m > 0."""
    c = np.asarray(p_CS, float)
    return np.outer(c, c) - (c @ c - radius_m**2) * np.eye(3)


def pixel_conic(camera: PinholeCamera, Q: np.ndarray) -> np.ndarray:
    """A cone Q in camera coordinates as a conic in homogeneous pixels: K^-T Q K^-1."""
    Ki = camera.K_inv
    return Ki.T @ Q @ Ki


def conic_center(C: np.ndarray) -> np.ndarray:
    """Centre (2,) of the conic x^T C x = 0 (homogeneous x = (u, v, 1))."""
    return np.linalg.solve(C[:2, :2], -C[:2, 2])


def conic_area(C: np.ndarray) -> float:
    """Area enclosed by an ellipse conic C (3x3, pixels): pi k / sqrt(det A) with A = C[:2, :2]
    normalized to be positive definite and k = x0^T A x0 - c the level at the centre."""
    C = C if C[0, 0] > 0 else -C
    A, b, c = C[:2, :2], C[:2, 2], C[2, 2]
    x0 = np.linalg.solve(A, -b)
    k = float(x0 @ A @ x0 - c)
    det = float(np.linalg.det(A))
    if det <= 0 or k <= 0:
        return 0.0
    return float(np.pi * k / np.sqrt(det))


def sphere_image_center(camera: PinholeCamera, p_CS: np.ndarray, radius_m: float) -> np.ndarray:
    """Centre (2,) px of the ellipse that is the image of a sphere (= its area centroid).

    Differs from camera.project(p_CS), the perspective bias, by about
    r^2 / Z^2 * rho (1 + rho^2) in normalized units at radial distance rho.
    """
    return conic_center(pixel_conic(camera, sphere_cone(p_CS, radius_m)))


def cone_axis_center(camera: PinholeCamera, C_px: np.ndarray) -> np.ndarray:
    """The projection (2,) px of the axis of the circular cone whose image is the conic C_px.

    Lifts C_px to camera coordinates (K^T C K); for a circular cone one eigenvalue has the
    sign opposite to the other two, and its eigenvector is the axis.
    """
    Q = camera.K.T @ C_px @ camera.K
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    odd = 0 if np.sign(w[0]) != np.sign(w[1]) and np.sign(w[1]) == np.sign(w[2]) else 2
    if np.sign(w[0]) == np.sign(w[1]) == np.sign(w[2]):
        raise ValueError("cone_axis_center: the conic is not the image of a real cone")
    a = V[:, odd]
    if abs(a[2]) < 1e-12:
        raise ValueError("cone_axis_center: cone axis parallel to the image plane")
    return np.array([camera.fx * a[0] / a[2] + camera.cx, camera.fy * a[1] / a[2] + camera.cy])


def moments_conic(center: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The ellipse conic (3x3, pixels) of a filled ellipse with area centroid `center` (2,)
    and covariance `cov` (2x2): (x - c)^T (4 cov)^-1 (x - c) = 1."""
    A = np.linalg.inv(4.0 * cov)
    b = -A @ center
    C = np.zeros((3, 3))
    C[:2, :2], C[:2, 2], C[2, :2] = A, b, b
    C[2, 2] = center @ A @ center - 1.0
    return C


# ----------------------------------------------------------------------------- pixels
def classify_pixels(rgb: np.ndarray, params: DetectorParams, n_marks: int = 8
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels that belong to a mark: (rows, cols, mark index, value in [0, 255]), by hue.

    rgb: (H, W, 3|4) uint8. Only saturated, bright pixels are classified.
    """
    idx, k, value = _classify_flat(rgb.reshape(-1, rgb.shape[-1]), params, n_marks)
    rows, cols = np.divmod(idx, rgb.shape[1])
    return rows, cols, k, value


def _classify_flat(px: np.ndarray, params: DetectorParams, n_marks: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`classify_pixels` of pixels px (P, 3|4) uint8: (index in px, mark index, value)."""
    r8, g8, b8 = px[:, 0], px[:, 1], px[:, 2]
    mx = np.maximum(np.maximum(r8, g8), b8)
    mn = np.minimum(np.minimum(r8, g8), b8)
    # Integer pre-screen (value and saturation), then exact float tests on the few left.
    cand = (mx >= int(np.ceil(params.min_value * 255.0))) & (mx - mn >= (mx >> 2))
    idx = np.flatnonzero(cand)
    vmax = mx[idx].astype(float)
    chroma = vmax - mn[idx]
    keep = chroma >= params.min_saturation * vmax
    idx, vmax, chroma = idx[keep], vmax[keep], chroma[keep]
    r, g, b = r8[idx].astype(float), g8[idx].astype(float), b8[idx].astype(float)
    hue = np.where(vmax == r, ((g - b) / chroma) % 6.0,
                   np.where(vmax == g, (b - r) / chroma + 2.0, (r - g) / chroma + 4.0)) * 60.0
    k = np.round(hue / 45.0).astype(int) % 8
    off = np.abs((hue - MARK_HUES_DEG[k] + 180.0) % 360.0 - 180.0)
    ok = (off <= params.hue_tolerance_deg) & (k < n_marks)
    return idx[ok], k[ok], vmax[ok]


def _blob_moments(rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area centroid (2,) px (u, v) of pixel squares and their covariance (2x2) px^2, with
    each unit square's own variance 1/12 included (exact second moments of the region)."""
    uv = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(float)
    c = uv.mean(axis=0)
    d = uv - c
    cov = d.T @ d / len(uv) + np.eye(2) / 12.0
    return c, cov


def level_set_center(camera: PinholeCamera, rows: np.ndarray, cols: np.ndarray,
                     values: np.ndarray, levels: tuple[float, ...], min_area_px: int,
                     cone_correction: bool = True) -> np.ndarray:
    """Projected sphere centre (2,) px from one blob's pixels (rows, cols) and values.

    For each level f in `levels`, the pixels at least f x as bright as the blob's peak form an
    ellipse, the image of a cone about the ray to the centre (Lambert shading from a light
    at the camera centre is a function of the angle from that ray); each gives the axis
    exactly up to pixel quantization (`cone_axis_center` of its moment conic). The levels'
    estimates are averaged, weighted by their areas, which averages down the quantization.

    The level sets are prefixes of the pixels sorted by brightness, so their moments come
    from one cumulative sum, and the levels' cones are solved in one batched eigh.
    """
    m = _level_moments(rows, cols, values, levels, min_area_px)
    if m is None:
        raise ValueError("level_set_center: no level with enough pixels")
    if not cone_correction:
        return _weighted_center(m, m[:, 1:3])
    centers, ok, _ = _cone_axis_centers(camera, m)
    if not ok.all():
        raise ValueError("cone_axis_center: the conic is not the image of a real cone, or its "
                         "axis is parallel to the image plane")
    return _weighted_center(m, centers)


def angular_radius(tan2_level0: float | np.ndarray, peak: float | np.ndarray,
                   p: DetectorParams) -> tuple[float | np.ndarray, float | np.ndarray]:
    """(r / |c|, k), elementwise for arrays (K,) of blobs: the sine of a ball's angular
    radius (|c| its centre's distance, m) from the half-angle beta of its first level set's
    cone (tan^2 beta, `_cone_axis_centers`) and the blob's peak brightness (0-255), the
    depth of a mark of known size from colour alone; and k = sqrt(1 - f^2), the first
    level's contour's size relative to the silhouette's.

    Lambert shading from a light at the camera centre is peak cos(incidence), and a ray at
    angle beta from the centre's ray meets the ball at sin(incidence) = |c| sin(beta) / r, so
    the level-f contour is the cone sin(beta) = (r / |c|) sqrt(1 - f^2). The first level set
    holds the pixels at least max(levels[0] peak, min_value 255) bright, 8-bit values
    rounded: its contour lies half a grey level below that bound.
    """
    bound = np.maximum(np.ceil(p.levels[0] * peak), math.ceil(p.min_value * 255.0))
    f = np.minimum((bound - 0.5) / peak, 0.999)
    sin_beta = np.sqrt(tan2_level0 / (1.0 + tan2_level0))
    k = np.sqrt(1.0 - f * f)
    return sin_beta / k, k


def _weighted_center(m: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """The levels' centres (L, 2) averaged with their areas m[:, 0] as weights."""
    n = m[:, 0]
    return (n[:, None] * centers).sum(axis=0) / n.sum()


def _segments(seg: np.ndarray, n: int) -> np.ndarray:
    """Starts (n + 1,) of the n runs of a sorted group index seg (P,) with values 0..n-1:
    group s is [starts[s], starts[s + 1])."""
    return np.searchsorted(seg, np.arange(n + 1))


def _level_moments(rows: np.ndarray, cols: np.ndarray, values: np.ndarray,
                   levels: tuple[float, ...], min_area_px: int) -> np.ndarray | None:
    """Rows [n, cu, cv, cuu, cuv, cvv] (L, 6) of the blob's level sets (level_set_center):
    area (px), area centroid (px) and covariance (px^2, each pixel square's 1/12 included);
    None when there is no level. One blob of `_level_moments_batch`."""
    values = np.asarray(values)
    if not len(levels) or not len(values):
        return None
    m, valid = _level_moments_batch(np.zeros(len(values), dtype=int), np.asarray(rows),
                                    np.asarray(cols), values, 1, levels, min_area_px)
    return m[0][valid[0]] if valid[0, 0] else None


def _level_moments_batch(seg: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                         values: np.ndarray, n: int, levels: tuple[float, ...],
                         min_area_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The level sets' moments of n blobs at once, from their pixels (rows, cols, values)
    (P,) grouped by blob (seg (P,): each pixel's blob, sorted). Returns m (n, L, 6), rows as
    `_level_moments`', and valid (n, L) bool, the levels `_level_moments` keeps: the first
    when the blob has a pixel, then each while it has min_area_px pixels.

    A blob's level sets are prefixes of its pixels sorted by brightness, so their moments
    come from one cumulative sum (over every blob: the sums of integer pixel offsets are
    exact, so a blob's moments do not depend on the other blobs)."""
    lv = np.asarray(levels, float)
    starts = _segments(seg, n)
    st = starts[:-1]
    values = np.asarray(values, float)
    peak = np.maximum.reduceat(values, st)
    # Per blob, brightest first (stable); one sort key: blobs apart by more than any value.
    order = np.argsort(seg * (2.0 * np.abs(values).max() + 1.0) - values, kind="stable")
    vals = values[order]
    u = cols[order].astype(float) + 0.5
    v = rows[order].astype(float) + 0.5
    u_ref, v_ref = u[st], v[st]  # moments about a blob pixel: no cancellation
    du, dv = u - u_ref[seg], v - v_ref[seg]
    cum = np.cumsum(np.stack([du, dv, du * du, du * dv, dv * dv], axis=1), axis=0)
    counts = np.add.reduceat(vals[:, None] >= (lv[None, :] * peak[:, None])[seg], st, axis=0)
    valid = counts >= min_area_px
    if len(lv):
        valid[:, 0] = counts[:, 0] > 0  # the first level always counts
    valid = np.logical_and.accumulate(valid, axis=1)  # until the first too small one
    end = st[:, None] + np.maximum(counts, 1) - 1
    base = np.where((st > 0)[:, None], cum[np.maximum(st - 1, 0)], 0.0)
    sums = cum[end] - base[:, None, :]
    k = np.where(valid, counts, 1).astype(float)
    mu, mv = sums[..., 0] / k, sums[..., 1] / k
    m = np.stack([k, mu + u_ref[:, None], mv + v_ref[:, None],
                  sums[..., 2] / k - mu * mu + 1.0 / 12.0, sums[..., 3] / k - mu * mv,
                  sums[..., 4] / k - mv * mv + 1.0 / 12.0], axis=-1)
    return m, valid


def _cone_axis_centers(camera: PinholeCamera, m: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`cone_axis_center(camera, moments_conic(c, cov))` for the L ellipses of the moment
    rows m (L, 6) (`_level_moments`) at once: centres (L, 2) px, ok (L,) bool (False where
    the conic is not the image of a real cone or its axis is parallel to the image plane;
    that row's centre is then meaningless) and tan^2 (L,) of each cone's half-angle beta.

    A circular cone of axis a (unit) and half-angle beta is m^T (a a^T - cos^2 beta I) m = 0:
    eigenvalue sin^2 beta along a, -cos^2 beta twice, so tan^2 beta = -w_odd / w_pair (the
    pair's mean, for a cone made elliptical by pixel quantization)."""
    # The moment ellipse in normalized coordinates (x, y) = ((u - cx) / fx, (v - cy) / fy)
    # is the conic K^T C K of its pixel conic C: the cone itself, Q = [[A, b], [b^T, c]].
    fx, fy = camera.fx, camera.fy
    x, y = (m[:, 1] - camera.cx) / fx, (m[:, 2] - camera.cy) / fy
    sxx, sxy, syy = m[:, 3] / (fx * fx), m[:, 4] / (fx * fy), m[:, 5] / (fy * fy)
    det = 4.0 * (sxx * syy - sxy * sxy)  # det(4 cov) / 4, so A = inv(4 cov) below
    a11, a12, a22 = syy / det, -sxy / det, sxx / det
    b1, b2 = -(a11 * x + a12 * y), -(a12 * x + a22 * y)
    c = -(x * b1 + y * b2) - 1.0
    Q = np.stack([a11, a12, b1, a12, a22, b2, b1, b2, c], axis=1).reshape(-1, 3, 3)
    w, V = np.linalg.eigh(Q)
    s = np.sign(w)
    ok = ~((s[:, 0] == s[:, 1]) & (s[:, 1] == s[:, 2]))
    odd = np.where((s[:, 0] != s[:, 1]) & (s[:, 1] == s[:, 2]), 0, 2)
    rows = np.arange(len(odd))
    a = V[rows, :, odd]
    ok &= np.abs(a[:, 2]) >= 1e-12
    az = np.where(ok, a[:, 2], 1.0)
    pair = 0.5 * (w.sum(axis=1) - w[rows, odd])
    tan2 = np.where(ok, -w[rows, odd] / np.where(ok, pair, 1.0), 0.0)
    return np.stack([camera.fx * a[:, 0] / az + camera.cx,
                     camera.fy * a[:, 1] / az + camera.cy], axis=1), ok, tan2


def _level_centres(camera: PinholeCamera, m: np.ndarray, valid: np.ndarray,
                   p: DetectorParams, need_angle: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The n blobs' centres (n, 2) px from their level moments (`_level_moments_batch`: m
    (n, L, 6), valid (n, L)), every level's cone solved in one batched eigh: the levels'
    cone axes (plain centroids without p.cone_correction) averaged by area. ok (n,): the
    blob has a level, and every level's conic is a real cone's (with the cone correction)
    and so is the first level's (need_angle); tan2 (n,): tan^2 of the first level's cone's
    half-angle (`angular_radius`; 0 where not needed or not ok)."""
    n = len(m)
    per = valid.sum(axis=1)
    rows = m[valid]  # (K, 6), blob-major
    first = np.cumsum(per) - per
    owner = np.repeat(np.arange(n), per)
    ok = per > 0
    tan2 = np.zeros(n)
    if len(rows) and (p.cone_correction or need_angle):
        finite = np.isfinite(rows).all(axis=1)
        centres, ok_rows, tan2_rows = _cone_axis_centers(
            camera, np.where(finite[:, None], rows, [[1.0, camera.cx, camera.cy, 1.0, 0.0, 1.0]]))
        ok_rows &= finite
        if p.cone_correction:
            ok &= np.bincount(owner, weights=~ok_rows, minlength=n) == 0
        if need_angle:
            ok &= ok_rows[np.minimum(first, len(rows) - 1)]
            tan2 = np.where(ok, tan2_rows[np.minimum(first, len(rows) - 1)], 0.0)
    if not p.cone_correction:
        centres = rows[:, 1:3]
    uv = np.zeros((n, 2))
    if len(rows):
        w = rows[:, 0]
        total = np.bincount(owner, weights=w, minlength=n)
        total = np.where(total > 0, total, 1.0)
        uv = np.stack([np.bincount(owner, weights=w * centres[:, 0], minlength=n),
                       np.bincount(owner, weights=w * centres[:, 1], minlength=n)],
                      axis=1) / total[:, None]
    return uv, ok, tan2


def detect_marks(
    rgb: np.ndarray,
    depth: np.ndarray,
    camera: PinholeCamera,
    params: DetectorParams | None = None,
    n_marks: int = 8,
    regions: np.ndarray | None = None,
) -> MarkDetections:
    """Detect n_marks spherical marks in rgb (H, W, 3|4) uint8 and depth (H, W[, 1]) m or
    None (colour only: depths from the marks' size, the occluder test by colour).

    Returns centres (projected sphere centres, bias-corrected), centre depths and
    visibility; see the module docstring for the tests a visible mark passes. The centres
    do not depend on the depth image.

    regions: optional (n_marks, 4) int windows [u0, v0, u1, v1) px, one per mark (a row with
    u1 <= u0: none), e.g. `predict_regions`. A mark with a window is searched for only there;
    the result is the full-frame one whenever its blob and predicted silhouette lie inside the
    window. Marks without a window, and marks whose window fails (not visible there, or the
    blob reaches the window's edge), are searched for in the whole frame.
    `MarkDetections.searched_full` says which marks needed the whole frame.

    Every mark of one search (the windows, then the whole frame) is measured at once
    (`_measure_blobs`): one labelling, one cumulative sum, one batched eigh, one occluder
    test for all of them.
    """
    p = params or DetectorParams()
    rgb = np.asarray(rgb)
    if depth is not None:  # float32 as rendered (no copy: a few pixels are read per mark)
        depth = np.asarray(depth)
        if depth.dtype not in (np.float32, np.float64):
            depth = depth.astype(float)
        depth = depth.reshape(rgb.shape[:2])
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.dtype != np.uint8:
        raise ValueError(f"detect_marks: rgb must be (H, W, 3|4) uint8, got {rgb.shape} "
                         f"{rgb.dtype}")
    H, W = rgb.shape[:2]
    if (W, H) != (camera.width, camera.height):
        raise ValueError(f"detect_marks: image is {W}x{H}, camera is "
                         f"{camera.width}x{camera.height}")
    uv = np.zeros((n_marks, 2))
    Z = np.zeros(n_marks)
    reason = np.full(n_marks, _MISSING)
    area = np.zeros(n_marks, dtype=int)
    full = np.ones(n_marks, dtype=bool)  # marks still to search in the whole frame
    if regions is not None:
        marks, (r_w, uv_w, Z_w, area_w, held) = _search_windows(rgb, depth, camera, p,
                                                                 n_marks, regions)
        found = (r_w == _VISIBLE) & held
        i = marks[found]
        reason[i], uv[i], Z[i], area[i] = r_w[found], uv_w[found], Z_w[found], area_w[found]
        full[i] = False
    if full.any():
        rows, cols, k, value = classify_pixels(rgb, p, n_marks)
        keep = full[k]
        rows, cols, k, value = rows[keep], cols[keep], k[keep], value[keep]
        order = np.argsort(k, kind="stable")
        rows, cols, k, value = rows[order], cols[order], k[order], value[order]
        marks = np.unique(k)
        if len(marks):
            reason[marks], uv[marks], Z[marks], area[marks], _ = _measure_blobs(
                np.searchsorted(marks, k), rows, cols, value, len(marks), depth, camera, p)
    visible = reason == _VISIBLE
    uv[~visible] = 0.0
    Z[~visible] = 0.0
    return MarkDetections(uv=uv, depth=Z, visible=visible, reason=reason, area=area,
                          searched_full=full if regions is not None else np.ones(n_marks, bool))


def _search_windows(rgb: np.ndarray, depth, camera: PinholeCamera, p: DetectorParams,
                    n_marks: int, regions: np.ndarray) -> tuple[np.ndarray, tuple]:
    """(marks (M,), `_measure_blobs`' arrays for them) for the marks whose window (regions
    (n_marks, 4) [u0, v0, u1, v1) px, clipped to the image) holds pixels of their colour
    away from the window's edge. Every window's pixels are classified in one call and
    measured in one `_measure_blobs`."""
    H, W = rgb.shape[:2]
    win = np.asarray(regions, dtype=int).reshape(n_marks, 4).copy()
    win[:, :2] = np.maximum(win[:, :2], 0)
    win[:, 2] = np.minimum(win[:, 2], W)
    win[:, 3] = np.minimum(win[:, 3], H)
    marks = np.flatnonzero((win[:, 2] - win[:, 0] >= 3) & (win[:, 3] - win[:, 1] >= 3))
    nothing = (np.zeros(0, int), (np.zeros(0, int), np.zeros((0, 2)), np.zeros(0),
                                  np.zeros(0, int), np.zeros(0, bool)))
    if not len(marks):
        return nothing
    u0, v0, u1, v1 = win[marks].T
    ww, hh = u1 - u0, v1 - v0
    starts = np.concatenate([[0], np.cumsum(ww * hh)])
    crops = np.concatenate([rgb[b:d, a:c].reshape(-1, rgb.shape[2]) for a, b, c, d in win[marks]])
    idx, k, value = _classify_flat(crops, p, n_marks)
    owner = np.searchsorted(starts, idx, side="right") - 1  # the window of each pixel
    mine = k == marks[owner]  # a window looks for its own mark's colour only
    idx, owner, value = idx[mine], owner[mine], value[mine]
    if not len(idx):
        return nothing
    local = idx - starts[owner]
    r, c = local // ww[owner], local % ww[owner]
    first = np.concatenate([[True], owner[1:] != owner[:-1]])  # owner is sorted
    present, seg = owner[first], np.cumsum(first) - 1
    st = _segments(seg, len(present))[:-1]
    # A blob on the window's edge may go on outside it (an early exit: the silhouette test
    # in _sphere_checks would send it to the full frame too).
    pu0, pv0, pu1, pv1, pw, ph = u0[present], v0[present], u1[present], v1[present], \
        ww[present], hh[present]
    edge = (((np.minimum.reduceat(r, st) == 0) & (pv0 > 0))
            | ((np.minimum.reduceat(c, st) == 0) & (pu0 > 0))
            | ((np.maximum.reduceat(r, st) == ph - 1) & (pv1 < H))
            | ((np.maximum.reduceat(c, st) == pw - 1) & (pu1 < W)))
    if edge.all():
        return nothing
    inner = ~edge[seg]
    renumber = np.cumsum(~edge) - 1
    found = present[~edge]
    return marks[found], _measure_blobs(renumber[seg[inner]], r[inner] + v0[owner[inner]],
                                        c[inner] + u0[owner[inner]], value[inner], len(found),
                                        depth, camera, p, win[marks[found]])


ROI_MARGIN_PX = 4.0  # added to a window's half size beyond the mark's predicted silhouette


def predict_regions(
    uv_last: np.ndarray,
    visible_last: np.ndarray,
    Z_last: np.ndarray,
    uv_prev: np.ndarray,
    visible_prev: np.ndarray,
    camera: PinholeCamera,
    radius_m: float,
    margin_px: float = ROI_MARGIN_PX,
) -> np.ndarray:
    """Search windows (N, 4) int [u0, v0, u1, v1) px around each mark's predicted centre.

    The prediction is the last detection moved by its last motion (uv_last - uv_prev, when
    the mark was visible in both frames, else no motion). The window's half size covers the
    predicted silhouette with the occlusion test's ring around it (1.5 r_px + 2 px, r_px =
    max(fx, fy) r / Z), the motion once more (the prediction's own error), and margin_px.
    A mark not visible in the last frame has no window (a row of zeros): a full-frame search.
    """
    uv_last = np.asarray(uv_last, float).reshape(-1, 2)
    uv_prev = np.asarray(uv_prev, float).reshape(-1, 2)
    vis = np.asarray(visible_last, bool) & (np.asarray(Z_last, float) > 0)
    moving = vis & np.asarray(visible_prev, bool)
    motion = np.where(moving[:, None], uv_last - uv_prev, 0.0)
    centre = uv_last + motion
    Z = np.where(vis, Z_last, 1.0)
    r_px = max(camera.fx, camera.fy) * radius_m / Z
    half = 1.5 * r_px + 2.0 + np.abs(motion).max(axis=1) + margin_px
    out = np.zeros((len(uv_last), 4), dtype=int)
    lo = np.floor(centre - half[:, None]).astype(int)
    hi = np.ceil(centre + half[:, None]).astype(int) + 1
    out[vis] = np.concatenate([lo, hi], axis=1)[vis]
    return out




def _pieces(labels: np.ndarray, p: DetectorParams) -> tuple[int, int, np.ndarray | None]:
    """(reason, area, in_main) of one mark's classified pixels from the labels (P,) 1..n of
    their 8-connected pieces: the largest piece is the mark, of `area` px; reason VISIBLE
    when it may be measured (in_main (P,) bool: its pixels), else TOO_SMALL or OCCLUDED (a
    second piece of real size: the blob is cut, e.g. by a thin occluder; in_main None)."""
    sizes = np.bincount(labels)[1:]
    main = int(np.argmax(sizes)) + 1
    area = int(sizes[main - 1])
    if area < p.min_area_px:
        return _TOO_SMALL, area, None
    if len(sizes) > 1 and np.sort(sizes)[-2] >= max(p.min_area_px // 4, 0.05 * area):
        return _OCCLUDED, area, None
    return _VISIBLE, area, labels == main


def _main_blob(rows, cols, values, p: DetectorParams):
    """(reason, rows, cols, values, area) of the largest 8-connected piece of one mark's
    classified pixels (`_pieces`); the pixels are the piece's when VISIBLE, else all."""
    r0, c0 = rows.min(), cols.min()
    mask = np.zeros((rows.max() - r0 + 1, cols.max() - c0 + 1), dtype=bool)
    mask[rows - r0, cols - c0] = True
    labels = ndimage.label(mask, structure=EIGHT_CONNECTED)[0]
    reason, area, in_main = _pieces(labels[rows - r0, cols - c0], p)
    if in_main is None:
        return reason, rows, cols, values, area
    return reason, rows[in_main], cols[in_main], values[in_main], area


def _components(seg: np.ndarray, rows: np.ndarray, cols: np.ndarray, n: int,
                p: DetectorParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_main_blob` of n marks at once, from their classified pixels (rows, cols) (P,)
    grouped by mark (seg (P,), sorted): reason (n,), area (n,) px and main (P,) bool, the
    pixels of each mark's largest piece. One labelling: the marks' bounding boxes stacked in
    one image, a blank row between two, so that a mark's pieces are consecutive labels."""
    starts = _segments(seg, n)
    st = starts[:-1]
    r0, c0 = np.minimum.reduceat(rows, st), np.minimum.reduceat(cols, st)
    h = np.maximum.reduceat(rows, st) - r0 + 2  # + the blank row
    w = np.maximum.reduceat(cols, st) - c0 + 1
    at = ((np.cumsum(h) - h)[seg] + rows - r0[seg], cols - c0[seg])
    mask = np.zeros((int(h.sum()), int(w.max())), dtype=bool)
    mask[at] = True
    labels = ndimage.label(mask, structure=EIGHT_CONNECTED)[0][at]
    lo, hi = np.minimum.reduceat(labels, st), np.maximum.reduceat(labels, st)
    area = np.diff(starts)
    reason = np.where(area >= p.min_area_px, _VISIBLE, _TOO_SMALL)
    main = np.ones(len(seg), dtype=bool)
    for s in np.flatnonzero(hi > lo):  # a mark in pieces (cut by an occluder): rare
        sl = slice(starts[s], starts[s + 1])
        reason[s], area[s], in_main = _pieces(labels[sl] - lo[s] + 1, p)
        main[sl] = False if in_main is None else in_main
    return reason, area, main


def _measure_blobs(seg: np.ndarray, rows: np.ndarray, cols: np.ndarray, values: np.ndarray,
                   n: int, depth, camera: PinholeCamera, p: DetectorParams,
                   windows: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n marks measured from their classified pixels (rows, cols, values) (P,), grouped by
    mark (seg (P,), sorted): the largest piece, its level sets' centre, the silhouette's
    tests (`_silhouettes`) and the occluder test (`_occluded`), all marks at once.

    Returns reason (n,) Reason codes, uv (n, 2) px, Z (n,) m (0 where not visible), area
    (n,) px and held (n,) bool: with search windows (n, 4) [u0, v0, u1, v1) px, False for a
    mark whose window does not hold the region the tests look at (then only a full-frame
    search decides); all True without."""
    reason, area, main = _components(seg, rows, cols, n, p)
    uv, Z, held = np.zeros((n, 2)), np.zeros(n), np.ones(n, dtype=bool)
    vis = reason == _VISIBLE
    blobs = np.flatnonzero(vis)
    if not len(blobs):
        return reason, uv, Z, area, held
    keep = main & vis[seg]
    bseg = (np.cumsum(vis) - 1)[seg[keep]]
    rows, cols, values = rows[keep], cols[keep], values[keep]
    m, valid = _level_moments_batch(bseg, rows, cols, values, len(blobs), p.levels,
                                    p.min_area_px)
    centres, ok, tan2 = _level_centres(camera, m, valid, p, depth is None)
    reason[blobs[~ok]] = _OCCLUDED
    if not ok.any():
        return reason, uv, Z, area, held
    peak = np.maximum.reduceat(values, _segments(bseg, len(blobs))[:-1])
    j = np.flatnonzero(ok)  # the blobs measured on, and their marks s
    s = blobs[j]
    angular = None if depth is not None else angular_radius(tan2[j], peak[j], p)
    sil = _silhouettes(centres[j], area[s], depth, camera, p,
                       None if windows is None else windows[s], angular)
    reason[s] = sil.reason
    held[s] = sil.held
    test = np.flatnonzero((sil.reason == _VISIBLE) & sil.held)
    if len(test):
        test_of = np.full(len(blobs), -1)  # each blob's index among the tested ones
        test_of[j[test]] = np.arange(len(test))
        occluded = _occluded(sil, test, depth, camera, p, test_of[bseg], rows, cols)
        reason[s[test[occluded]]] = _OCCLUDED
        seen = test[~occluded]
        uv[s[seen]] = centres[j[seen]]
        Z[s[seen]] = sil.Zc[seen]
    return reason, uv, Z, area, held


class _Silhouettes(NamedTuple):
    """`_silhouettes` of K blobs, arrays (K, ...): reason (Reason codes; VISIBLE: passed so
    far), held (the search window holds the tests' region), Zc (m) and C (K, 3) m the
    ball's centre in the camera frame, the image ellipse's centre (eu, ev) px and area px^2,
    the first level's contour size relative to the silhouette's (`contour`: colour test;
    None with depth) and box (K, 4) [u0, v0, u1, v1) px, which holds the silhouette."""

    reason: np.ndarray
    held: np.ndarray
    Zc: np.ndarray
    C: np.ndarray
    eu: np.ndarray
    ev: np.ndarray
    pred_area: np.ndarray
    contour: np.ndarray | None
    box: np.ndarray


def _silhouettes(uv: np.ndarray, area: np.ndarray, depth, camera: PinholeCamera,
                 p: DetectorParams, windows: np.ndarray | None = None,
                 angular: tuple[np.ndarray, np.ndarray] | None = None) -> _Silhouettes:
    """The tests of K blobs of `area` (K,) px whose centres are uv (K, 2) px, before the
    occluder test: each centre's depth, the border and fill tests (reason), and whether the
    search window (windows (K, 4) [u0, v0, u1, v1) px, clipped to the image) holds the
    region the occluder test may look at (the predicted silhouette with a ring around it).

    Depth: sampled from the depth image (bilinear at the centre: the ball's front along the
    ray m (unit) to its centre, |C| - r), or without one (depth None) |c| = r / (r/|c|)
    (`angular`: r/|c| and the first level's contour size, `angular_radius`)."""
    K = len(uv)
    r = p.mark_radius_m
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    W, H = camera.width, camera.height
    reason = np.full(K, _VISIBLE)
    with np.errstate(all="ignore"):  # failed rows are flagged, their numbers not used
        rx, ry = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
        m_z = 1.0 / np.sqrt(rx * rx + ry * ry + 1.0)
        if depth is None:
            good = (0.0 < angular[0]) & (angular[0] < 1.0)
            Zc = r / np.where(good, angular[0], 1.0) * m_z  # |c| m_z
            failed = _OCCLUDED
        else:
            z_s = _bilinear(depth, uv)
            good = np.isfinite(z_s)
            Zc = np.where(good, z_s, 1.0) + r * m_z
            failed = _NO_DEPTH
        Cx, Cy, Cz = rx * Zc, ry * Zc, Zc
        eu, ev, hu, hv, pred_area, bounded = _sphere_ellipses(fx, fy, cx, cy, Cx, Cy, Cz, r)
        margin = p.border_margin_px
        E, half = np.stack([eu, ev], axis=1), np.stack([hu, hv], axis=1)  # (K, 2) px
        size = np.array([W, H])
        border = ~bounded | ((E - half < margin) | (E + half > size - margin)).any(axis=1)
        reason[area < p.min_fill * pred_area] = _OCCLUDED
        reason[border] = _BORDER
        reason[~good] = failed
        ok = (reason == _VISIBLE)[:, None]
        E, half = np.where(ok, E, 0.0), np.where(ok, half, 0.0)
        rad = np.sqrt(np.where(ok, pred_area[:, None], 0.0) / math.pi) * 1.5 + 2.0
    # The region the tests may look at: the silhouette and a ring around it.
    lo = np.maximum(0, np.floor(E - rad)).astype(int)
    hi = np.minimum(size, np.ceil(E + rad)).astype(int)
    held = np.ones(K, dtype=bool)
    if windows is not None:
        held = (lo >= windows[:, :2]).all(axis=1) & (hi <= windows[:, 2:]).all(axis=1)
    # The occluder tests read only pixels whose centre's ray meets the ball (inside the
    # silhouette): its bounding box, a pixel wider on each side, within that region.
    box = np.concatenate([np.maximum(lo, np.floor(E - half).astype(int) - 1),
                          np.minimum(hi, np.ceil(E + half).astype(int) + 1)], axis=1)
    eu, ev = E[:, 0], E[:, 1]
    return _Silhouettes(reason, held, Zc, np.stack([Cx, Cy, Cz], axis=1), eu, ev, pred_area,
                        None if depth is not None else angular[1], box)


# The colour occluder test looks this far inside the first contour (px): at 0.1 px it flags
# 2-5 % of the visible marks of unfaulted renders, at 0.2 none (measured, both engines).
INNER_MARGIN_PX = 0.2


def _occluded(sil: _Silhouettes, test: np.ndarray, depth, camera: PinholeCamera,
              p: DetectorParams, owner: np.ndarray, rows: np.ndarray, cols: np.ndarray
              ) -> np.ndarray:
    """The occluder test of the K blobs sil[test] (`_silhouettes`; test (K,) indices):
    occluded (K,) bool. With a depth image: some pixel of a blob's box whose ray meets its
    predicted ball sees something nearer than the ball's surface along that ray by more
    than p.occluder_tolerance_m. Without (depth None), by colour: some pixel whose centre
    lies about INNER_MARGIN_PX inside the predicted first level's contour (the silhouette
    scaled by `contour`) is not one of the blob's own pixels, the blobs' pixels (rows,
    cols) (P,) with owner (P,) the index in `test` of each (-1: none): what is inside a
    ball's silhouette is the ball, or something in front of it.

    The blobs' boxes are laid end to end as one flat run of pixels, so the ray-sphere
    arithmetic is one numpy expression for all of them."""
    K = len(test)
    box = sil.box[test]
    u0, v0 = box[:, 0], box[:, 1]
    w, h = box[:, 2] - u0, box[:, 3] - v0
    size = w * h
    start = np.cumsum(size) - size
    t = np.repeat(np.arange(K), size)  # each pixel's blob
    local = np.arange(int(size.sum())) - start[t]
    col, row = u0[t] + local % w[t], v0[t] + local // w[t]
    C = sil.C[test]
    r = p.mark_radius_m
    k2 = (C[:, 0] * C[:, 0] + C[:, 1] * C[:, 1] + C[:, 2] * C[:, 2] - r * r)[t]
    Cx, Cy, Cz = C[t, 0], C[t, 1], C[t, 2]
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    if depth is not None:
        dx, dy = (col + 0.5 - cx) / fx, (row + 0.5 - cy) / fy  # rays (dx, dy, 1): t = Z
        dc = dx * Cx + dy * Cy + Cz
        dd = dx * dx + dy * dy + 1.0
        disc = dc * dc - dd * k2
        hit = disc > 0.0
        z_hit = (dc[hit] - np.sqrt(disc[hit])) / dd[hit]
        nearer = depth[row[hit], col[hit]] < z_hit - p.occluder_tolerance_m
        return np.bincount(t[hit][nearer], minlength=K) > 0
    # The silhouette is {pixel centres whose ray meets the ball}; its mean radius is
    # sqrt(area / pi), so shrinking it by the margin scales it by (1 - margin / radius).
    contour, pred_area, eu, ev = sil.contour[test], sil.pred_area[test], sil.eu[test], \
        sil.ev[test]
    scale = contour * (1.0 - INNER_MARGIN_PX / (contour * np.sqrt(pred_area / math.pi)))
    s_t = np.where(scale > 0.0, scale, 1.0)[t]
    eu_t, ev_t = eu[t], ev[t]
    du = (col + 0.5 - eu_t) / s_t + eu_t  # the inner ellipse scaled out to the silhouette
    dv = (row + 0.5 - ev_t) / s_t + ev_t
    dx, dy = (du - cx) / fx, (dv - cy) / fy
    dc = dx * Cx + dy * Cy + Cz
    inside = dc * dc - (dx * dx + dy * dy + 1.0) * k2 > 0.0
    o = np.asarray(owner)
    sel = o >= 0
    o, rr, cc = o[sel], np.asarray(rows)[sel], np.asarray(cols)[sel]
    sel = (rr >= v0[o]) & (rr < box[o, 3]) & (cc >= u0[o]) & (cc < box[o, 2])
    o, rr, cc = o[sel], rr[sel], cc[sel]
    mine = np.zeros(len(t), dtype=bool)
    mine[start[o] + (rr - v0[o]) * w[o] + (cc - u0[o])] = True
    return (np.bincount(t[inside & ~mine], minlength=K) > 0) & (scale > 0.0)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> float | np.ndarray:
    """img (H, W) sampled at continuous pixel coordinates uv (2,) or (K, 2) (pixel centres
    at +0.5), extrapolated from the nearest 2x2 cell beyond the outer centres: a float, or
    (K,)."""
    H, W = img.shape
    uv = np.asarray(uv, float)
    x, y = uv[..., 0] - 0.5, uv[..., 1] - 0.5
    j0 = np.clip(np.floor(x), 0, W - 2).astype(int)
    i0 = np.clip(np.floor(y), 0, H - 2).astype(int)
    fx, fy = x - j0, y - i0
    q00, q01 = img[i0, j0].astype(float), img[i0, j0 + 1].astype(float)
    q10, q11 = img[i0 + 1, j0].astype(float), img[i0 + 1, j0 + 1].astype(float)
    out = (1 - fy) * ((1 - fx) * q00 + fx * q01) + fy * ((1 - fx) * q10 + fx * q11)
    return float(out) if uv.ndim == 1 else out


def _sphere_ellipses(fx: float, fy: float, cx: float, cy: float, Cx: np.ndarray,
                     Cy: np.ndarray, Cz: np.ndarray, r: float) -> tuple[np.ndarray, ...]:
    """The images of K spheres (centres (Cx, Cy, Cz) (K,) m in the camera frame, radius r
    m): centre u, v px, half extents along u, v px, area px^2 (K,) each, and bounded (K,)
    bool (False: not a bounded ellipse; the other numbers are then meaningless). Closed
    form of pixel_conic(sphere_cone(...)) with conic_center, conic_area and the extents of
    _silhouette_touches_border."""
    k2 = Cx * Cx + Cy * Cy + Cz * Cz - r * r  # Q = c c^T - k2 I, K^-1 = diag-affine
    ix, iy = 1.0 / fx, 1.0 / fy
    ox, oy = -cx / fx, -cy / fy  # normalized x = ix u + ox, y = iy v + oy
    q11, q12, q13 = Cx * Cx - k2, Cx * Cy, Cx * Cz  # Q's entries
    q22, q23, q33 = Cy * Cy - k2, Cy * Cz, Cz * Cz - k2
    # C = Ki^T Q Ki with Ki = [[ix, 0, ox], [0, iy, oy], [0, 0, 1]].
    a11, a12, a22 = ix * ix * q11, ix * iy * q12, iy * iy * q22
    b1 = ix * (q11 * ox + q12 * oy + q13)
    b2 = iy * (q12 * ox + q22 * oy + q23)
    c = (ox * (q11 * ox + q12 * oy + q13) + oy * (q12 * ox + q22 * oy + q23)
         + (q13 * ox + q23 * oy + q33))
    sign = np.where(a11 < 0, -1.0, 1.0)  # normalize: A positive definite
    a11, a12, a22, b1, b2, c = (sign * x for x in (a11, a12, a22, b1, b2, c))
    det = a11 * a22 - a12 * a12
    eu = -(a22 * b1 - a12 * b2) / det  # (the caller ignores the floating-point warnings)
    ev = -(a11 * b2 - a12 * b1) / det
    k = a11 * eu * eu + 2 * a12 * eu * ev + a22 * ev * ev - c
    bounded = (det > 0) & (k > 0)
    return (eu, ev, np.sqrt(k * a22 / det), np.sqrt(k * a11 / det),
            math.pi * k / np.sqrt(det), bounded)


def _silhouette_touches_border(C_px: np.ndarray, W: int, H: int, margin: float) -> bool:
    """True when the ellipse C_px reaches within `margin` px of the image border."""
    C = C_px if C_px[0, 0] > 0 else -C_px
    A = C[:2, :2]
    x0 = np.linalg.solve(A, -C[:2, 2])
    k = float(x0 @ A @ x0 - C[2, 2])
    if k <= 0:
        return True
    # Half extents of {x: (x - x0)^T A (x - x0) <= k} along u and v.
    Ainv = np.linalg.inv(A)
    hu, hv = np.sqrt(k * Ainv[0, 0]), np.sqrt(k * Ainv[1, 1])
    return bool(x0[0] - hu < margin or x0[0] + hu > W - margin
                or x0[1] - hv < margin or x0[1] + hv > H - margin)


# ----------------------------------------------------------------------------- faults
def apply_image_faults(
    rgb: np.ndarray,
    noise_std: float = 0.0,
    blur_px: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """The image (H, W, 3) uint8 after a Gaussian blur of std blur_px (px) and additive
    Gaussian noise of std noise_std (8-bit grey levels), clipped to [0, 255]."""
    if noise_std < 0 or blur_px < 0 or not np.isfinite(noise_std + blur_px):
        raise ValueError(f"apply_image_faults: noise_std and blur_px must be >= 0, got "
                         f"{noise_std}, {blur_px}")
    img = np.asarray(rgb)[..., :3]
    if noise_std == 0.0 and blur_px == 0.0:
        return np.ascontiguousarray(img)
    out = img.astype(np.float32)
    if blur_px > 0.0:
        out = ndimage.gaussian_filter(out, sigma=(blur_px, blur_px, 0.0), mode="nearest")
    if noise_std > 0.0:
        if rng is None:
            raise ValueError("apply_image_faults: image noise needs a seeded rng")
        out = out + rng.normal(0.0, noise_std, size=out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
