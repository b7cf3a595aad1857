"""What the eye-in-hand camera measures of a target's marks: projection, visibility, noise.

Frames: W world, C camera (X right, Y down, Z forward), T target; poses are 4x4 X_AB.
"""

from __future__ import annotations

import math

import numpy as np

from common import seeds
from common.jit import njit
from vision.camera import PinholeCamera
from vision.errors import NonFiniteInputError


def observe_marks(
    camera: PinholeCamera, X_WC: np.ndarray, X_WT: np.ndarray, p_TM: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project marks p_TM (N, 3) m of target T seen from camera pose X_WC.

    Returns uv (N, 2) px, Z (N,) m and visible (N,) bool (in front and inside the image).
    """
    R_WC, p_WC = X_WC[:3, :3], X_WC[:3, 3]
    p_WM = p_TM @ X_WT[:3, :3].T + X_WT[:3, 3]
    p_CM = (p_WM - p_WC) @ R_WC  # R_CW (p_WM - p_WC), row-wise
    uv, Z = camera.project(p_CM)
    return uv, Z, camera.visible(uv, Z)


def observe_marks_unchecked(
    camera: PinholeCamera, X_WC: np.ndarray, X_WT: np.ndarray, p_TM: np.ndarray,
    min_depth: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observe_marks for finite 4x4 poses and marks (N, 3) (the per-frame path): the same
    projection and visibility rule (PinholeCamera.project / visible) in a few array ops."""
    return project_marks_unchecked(camera, X_WC, marks_in_world(X_WT, p_TM), min_depth)


def marks_in_world(X_WT: np.ndarray, p_TM: np.ndarray) -> np.ndarray:
    """p_WM (N, 3) m of marks p_TM (N, 3) on a target at X_WT (4x4), as observe_marks forms
    them (constant for a static target: the projector keeps them)."""
    return p_TM @ X_WT[:3, :3].T + X_WT[:3, 3]


def project_marks_unchecked(
    camera: PinholeCamera, X_WC: np.ndarray, p_WM: np.ndarray, min_depth: float = 1e-6
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observe_marks_unchecked from the marks' world positions p_WM (N, 3) m (finite):
    (uv (N, 2) px, Z (N,) m, visible (N,) bool): project_marks_frame, split."""
    return split_frame(project_marks_frame(camera, X_WC, p_WM, min_depth), p_WM.shape[0])


def project_marks_frame(
    camera: PinholeCamera, X_WC: np.ndarray, p_WM: np.ndarray, min_depth: float = 1e-6
) -> np.ndarray:
    """The projection of marks p_WM (N, 3) m (finite) from X_WC (4x4) as one frame vector
    (4N,) = [uv rows (2N) px, Z (N) m, visible (N) 1/0] (vision.frame_pipeline's layout), in
    one compiled pass (_project_kernel). Raises NonFiniteInputError if it overflowed."""
    frame, finite = _project_kernel(X_WC, p_WM, camera.fx, camera.fy, camera.cx, camera.cy,
                                    camera.width, camera.height, min_depth)
    if not finite:
        raise NonFiniteInputError("p_CP: coordinates too large, projection overflowed")
    return frame


def split_frame(frame: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(uv (n, 2), Z (n,), visible (n,) bool) of a frame (4n,) = [uv, Z, visible 1/0]
    (uv and Z are views)."""
    return frame[: 2 * n].reshape(n, 2), frame[2 * n : 3 * n], frame[3 * n :] > 0.5


@njit
def _project_kernel(X_WC: np.ndarray, p_WM: np.ndarray, fx: float, fy: float, cx: float,
                    cy: float, width: int, height: int, min_depth: float):
    """The pinhole projection of marks p_WM (N, 3) m seen from X_WC (4x4):

        p_CM = R_WC^T (p_WM - p_WC),  Z = p_CM,z,
        (u, v) = (fx X, fy Y) / max(Z, min_depth) + (cx, cy),
        visible = Z > min_depth and 0 <= u < width and 0 <= v < height

    (PinholeCamera.project and visible). Returns (frame (4N,) = [u1 v1 u2 v2 ..., Z,
    visible 1/0], finite: every uv and Z finite; a NaN Z propagates into uv, as np.maximum
    does, and an infinite one is flagged too, so a non-finite X_WC is always caught)."""
    n = p_WM.shape[0]
    frame = np.empty(4 * n)
    finite = True
    for i in range(n):
        d0 = p_WM[i, 0] - X_WC[0, 3]
        d1 = p_WM[i, 1] - X_WC[1, 3]
        d2 = p_WM[i, 2] - X_WC[2, 3]
        x = d0 * X_WC[0, 0] + d1 * X_WC[1, 0] + d2 * X_WC[2, 0]
        y = d0 * X_WC[0, 1] + d1 * X_WC[1, 1] + d2 * X_WC[2, 1]
        z = d0 * X_WC[0, 2] + d1 * X_WC[1, 2] + d2 * X_WC[2, 2]
        den = min_depth if z < min_depth else z  # np.maximum(z, min_depth): NaN stays NaN
        u = x * fx / den + cx
        v = y * fy / den + cy
        frame[2 * i] = u
        frame[2 * i + 1] = v
        frame[2 * n + i] = z
        finite = finite and math.isfinite(u) and math.isfinite(v) and math.isfinite(z)
        visible = z > min_depth and 0.0 <= u < width and 0.0 <= v < height
        frame[3 * n + i] = 1.0 if visible else 0.0
    return frame, finite


def _visible(camera: PinholeCamera, uv: np.ndarray, Z: np.ndarray, min_depth: float):
    """PinholeCamera.visible without its checks: in front and inside [0, w) x [0, h), for
    finite uv (N, 2) and Z (N,) (scalar comparisons: cheaper than nine array ops for N ~ 8)."""
    w, h = camera.width, camera.height
    return np.array([z > min_depth and 0.0 <= u < w and 0.0 <= v < h
                     for (u, v), z in zip(uv.tolist(), Z.tolist(), strict=True)], dtype=bool)


def measure_marks(
    camera: PinholeCamera,
    X_WC: np.ndarray,
    X_WT: np.ndarray,
    p_TM: np.ndarray,
    noise_px: float,
    seed: int,
    frame_index: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observe_marks plus Gaussian pixel noise (std noise_px) seeded by (seed, frame_index)
    (common.seeds.pixel_noise), for finite 4x4 poses and marks (N, 3) (the per-frame path;
    the scenario and the ports check them).

    The same (seed, frame) always gives the same noise, whatever the evaluation order, so the
    Drake loop and the kinematic loop see identical frames.
    """
    uv, Z, vis = observe_marks_unchecked(camera, X_WC, X_WT, p_TM)
    if noise_px > 0.0:
        rng = np.random.default_rng(seeds.pixel_noise(seed, frame_index))
        uv = uv + rng.normal(0.0, noise_px, size=uv.shape)
        vis = _visible(camera, uv, Z, 1e-6)
    return uv, Z, vis
