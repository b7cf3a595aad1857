"""What the eye-in-hand camera measures of a target's marks: projection, visibility, noise.

Frames: W world, C camera (X right, Y down, Z forward), T target; poses are 4x4 X_AB.
"""

from __future__ import annotations

import numpy as np

from vision.camera import PinholeCamera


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


def measure_marks(
    camera: PinholeCamera,
    X_WC: np.ndarray,
    X_WT: np.ndarray,
    p_TM: np.ndarray,
    noise_px: float,
    seed: int,
    frame_index: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """observe_marks plus Gaussian pixel noise (std noise_px) seeded by (seed, frame_index).

    The same (seed, frame) always gives the same noise, whatever the evaluation order, so the
    Drake loop and the kinematic loop see identical frames.
    """
    uv, Z, _ = observe_marks(camera, X_WC, X_WT, p_TM)
    if noise_px > 0.0:
        rng = np.random.default_rng([seed, frame_index])
        uv = uv + rng.normal(0.0, noise_px, size=uv.shape)
    return uv, Z, camera.visible(uv, Z)
