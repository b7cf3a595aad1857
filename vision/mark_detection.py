"""Detect the target's 8 coloured spherical marks in a rendered colour + depth image.

No Drake: the per-frame work is compiled (numba, `vision.mark_kernels`, one call a frame),
the checks, errors and geometry helpers are here; scipy.ndimage blurs (the image faults).
Pixel coordinates follow `vision.camera`: pixel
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

import numpy as np
from scipy import ndimage

from vision import mark_kernels as mk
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


# The codes as plain ints (the kernels' codes, `vision.mark_kernels`).
_VISIBLE, _MISSING, _TOO_SMALL, _BORDER, _OCCLUDED, _NO_DEPTH = (int(r) for r in Reason)
assert (mk.VISIBLE, mk.MISSING, mk.TOO_SMALL, mk.BORDER, mk.OCCLUDED, mk.NO_DEPTH) == (
    _VISIBLE, _MISSING, _TOO_SMALL, _BORDER, _OCCLUDED, _NO_DEPTH)
INNER_MARGIN_PX = mk.INNER_MARGIN_PX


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
def _prm(p: DetectorParams) -> np.ndarray:
    """The kernels' float array of p's thresholds (`vision.mark_kernels.P_*`)."""
    prm = np.empty(mk.N_PRM)
    prm[mk.P_RADIUS], prm[mk.P_MIN_AREA] = p.mark_radius_m, p.min_area_px
    prm[mk.P_BORDER], prm[mk.P_MIN_FILL] = p.border_margin_px, p.min_fill
    prm[mk.P_OCC_TOL], prm[mk.P_MIN_V8] = p.occluder_tolerance_m, math.ceil(p.min_value * 255.0)
    prm[mk.P_MIN_SAT], prm[mk.P_HUE_TOL] = p.min_saturation, p.hue_tolerance_deg
    prm[mk.P_MIN_VALUE] = p.min_value
    return prm


def _cam(camera: PinholeCamera) -> np.ndarray:
    """The kernels' camera array [fx, fy, cx, cy, W, H]."""
    return np.array([camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height],
                    float)


def _rgb(rgb: np.ndarray, where: str) -> np.ndarray:
    """rgb as a C-contiguous (H, W, 3|4) uint8 array (no copy when it is one already)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.dtype != np.uint8:
        raise ValueError(f"{where}: rgb must be (H, W, 3|4) uint8, got {rgb.shape} {rgb.dtype}")
    return np.ascontiguousarray(rgb)


def classify_pixels(rgb: np.ndarray, params: DetectorParams, n_marks: int = 8
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels that belong to a mark: (rows, cols, mark index, value in [0, 255]), by hue.

    rgb: (H, W, 3|4) uint8. Only saturated, bright pixels are classified.
    """
    rgb = _rgb(rgb, "classify_pixels")
    return mk.classify_window(rgb, 0, 0, rgb.shape[0], rgb.shape[1], -1, _prm(params), n_marks)


def _blob_moments(rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area centroid (2,) px (u, v) of pixel squares and their covariance (2x2) px^2, with
    each unit square's own variance 1/12 included (exact second moments of the region)."""
    uv = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(float)
    c = uv.mean(axis=0)
    d = uv - c
    cov = d.T @ d / len(uv) + np.eye(2) / 12.0
    return c, cov


def _pixels(rows, cols, values) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols) as int64 and values as float64 arrays (P,), for the kernels."""
    return (np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(cols, dtype=np.int64),
            np.ascontiguousarray(values, dtype=np.float64))


def level_set_center(camera: PinholeCamera, rows: np.ndarray, cols: np.ndarray,
                     values: np.ndarray, levels: tuple[float, ...], min_area_px: int,
                     cone_correction: bool = True) -> np.ndarray:
    """Projected sphere centre (2,) px from one blob's pixels (rows, cols) and values.

    For each level f in `levels`, the pixels at least f x as bright as the blob's peak form an
    ellipse, the image of a cone about the ray to the centre (Lambert shading from a light
    at the camera centre is a function of the angle from that ray); each gives the axis
    exactly up to pixel quantization (the cone axis of its moment conic). The levels'
    estimates are averaged, weighted by their areas, which averages down the quantization.
    The first level always counts; the others while they have min_area_px pixels.

    The level sets are prefixes of the pixels sorted by brightness, so their moments come
    from one running sum (`vision.mark_kernels.level_centre`).
    """
    rows, cols, values = _pixels(rows, cols, values)
    u, v, status, _ = mk.level_centre(rows, cols, values, np.asarray(levels, float),
                                      int(min_area_px), _cam(camera), bool(cone_correction),
                                      False)
    if status == 1:
        raise ValueError("level_set_center: no level with enough pixels")
    if status == 2:
        raise ValueError("cone_axis_center: the conic is not the image of a real cone, or its "
                         "axis is parallel to the image plane")
    return np.array([u, v])


def angular_radius(tan2_level0: float | np.ndarray, peak: float | np.ndarray,
                   p: DetectorParams) -> tuple[float | np.ndarray, float | np.ndarray]:
    """(r / |c|, k), elementwise for arrays (K,) of blobs: the sine of a ball's angular
    radius (|c| its centre's distance, m) from the half-angle beta of its first level set's
    cone (tan^2 beta) and the blob's peak brightness (0-255), the depth of a mark of known
    size from colour alone; and k = sqrt(1 - f^2), the first level's contour's size relative
    to the silhouette's.

    Lambert shading from a light at the camera centre is peak cos(incidence), and a ray at
    angle beta from the centre's ray meets the ball at sin(incidence) = |c| sin(beta) / r, so
    the level-f contour is the cone sin(beta) = (r / |c|) sqrt(1 - f^2). The first level set
    holds the pixels at least max(levels[0] peak, min_value 255) bright, 8-bit values
    rounded: its contour lies half a grey level below that bound.
    """
    t, pk = np.asarray(tan2_level0, float), np.asarray(peak, float)
    if t.ndim == 0 and pk.ndim == 0:
        return mk.angular_radius_k(float(t), float(pk), float(p.levels[0]), p.min_value)
    t, pk = np.broadcast_arrays(t, pk)
    return mk.angular_radius_k(np.ascontiguousarray(t), np.ascontiguousarray(pk),
                               float(p.levels[0]), p.min_value)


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

    The whole frame's work is one compiled call (`vision.mark_kernels.detect_kernel`).
    """
    p = params or DetectorParams()
    rgb = _rgb(rgb, "detect_marks")
    H, W = rgb.shape[:2]
    if (W, H) != (camera.width, camera.height):
        raise ValueError(f"detect_marks: image is {W}x{H}, camera is "
                         f"{camera.width}x{camera.height}")
    if not 1 <= n_marks <= len(MARK_HUES_DEG):
        raise ValueError(f"detect_marks: n_marks must be 1..{len(MARK_HUES_DEG)}, got {n_marks}")
    has_depth = depth is not None
    if has_depth:  # float32 as rendered (no copy: a few pixels are read per mark)
        depth = np.asarray(depth)
        if depth.dtype not in (np.float32, np.float64):
            depth = depth.astype(float)
        depth = np.ascontiguousarray(depth.reshape(H, W))
    else:
        depth = _NO_DEPTH_IMAGE
    if regions is None:
        win = _NO_REGIONS[:n_marks]
    else:
        win = np.ascontiguousarray(np.asarray(regions).reshape(n_marks, 4), dtype=np.int64)
    reason, uv, Z, area, full = mk.detect_kernel(
        rgb, depth, has_depth, _cam(camera), _prm(p), np.asarray(p.levels, float),
        bool(p.cone_correction), n_marks, win, regions is not None)
    return MarkDetections(uv=uv, depth=Z, visible=reason == _VISIBLE, reason=reason, area=area,
                          searched_full=full)


_NO_DEPTH_IMAGE = np.zeros((2, 2), np.float32)  # the kernel's placeholder for depth None
_NO_REGIONS = np.zeros((len(MARK_HUES_DEG), 4), np.int64)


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





def _main_blob(rows, cols, values, p: DetectorParams):
    """(reason, rows, cols, values, area) of the largest 8-connected piece of one mark's
    classified pixels (`vision.mark_kernels.main_piece`); the pixels are the piece's when
    VISIBLE, else all."""
    rows, cols, values = _pixels(rows, cols, values)
    reason, area, in_main = mk.main_piece(rows, cols, int(p.min_area_px))
    if reason != _VISIBLE:
        return reason, rows, cols, values, area
    return reason, rows[in_main], cols[in_main], values[in_main], area


def _bilinear(img: np.ndarray, uv: np.ndarray) -> float | np.ndarray:
    """img (H, W) sampled at continuous pixel coordinates uv (2,) or (K, 2) (pixel centres
    at +0.5), extrapolated from the nearest 2x2 cell beyond the outer centres: a float, or
    (K,)."""
    img = np.ascontiguousarray(img)
    uv = np.asarray(uv, float)
    out = np.array([mk.bilinear(img, float(u), float(v)) for u, v in uv.reshape(-1, 2)])
    return float(out[0]) if uv.ndim == 1 else out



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
