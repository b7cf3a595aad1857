"""The gain networks' inputs (controllers.ann.network), from one frame or a batch.

Image quantities are normalized image coordinates x = K^-1 [u v 1] of the controller's
camera (camera frame C: X right, Y down), stacked per mark (x1, y1, x2, y2, ...):

    joint   (B, 10)  sin q2..q6, cos q2..q6 (rad)
    image   (B, 4N)  s (2N, zero where hidden), 1/Z (N, 1/m, zero where hidden), mask (N)
    trans   (B, 3N)  s (2N), 1/Z (N, 1/m), every mark visible

The batch builders take (B, ...) arrays (training, evaluation); the law's per-frame path
calls the one-sample builders below them, the same layout without the batch reshapes.
"""

from __future__ import annotations

import numpy as np


def joint_inputs(q: np.ndarray) -> np.ndarray:
    """(B, 10): [sin q2..q6, cos q2..q6]. J_C expressed in the camera frame does not depend on
    q1 (a base rotation moves the whole arm rigidly; tested), and its entries are polynomials
    in the sines and cosines of the others."""
    q = np.atleast_2d(np.asarray(q, float))
    return np.concatenate([np.sin(q[:, 1:]), np.cos(q[:, 1:])], axis=1)


def image_inputs(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(B, 4N): [s (2N, zero where hidden), 1/Z (N, zero where hidden), mask (N)]."""
    xy = np.asarray(xy, float).reshape(len(xy), -1, 2)
    m = np.asarray(visible, bool).reshape(len(xy), -1)
    Z = np.asarray(Z, float).reshape(m.shape)
    s = np.where(m[..., None], xy, 0.0).reshape(len(xy), -1)
    iz = np.where(m, 1.0 / np.where(m, Z, 1.0), 0.0)
    return np.concatenate([s, iz, m.astype(float)], axis=1)


def trans_inputs(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(B, 3N): [s (2N), 1/Z (N)] (all marks visible)."""
    xy = np.asarray(xy, float).reshape(len(xy), -1)
    return np.concatenate([xy, 1.0 / np.asarray(Z, float).reshape(len(xy), -1)], axis=1)


# ----------------------------------------------------------------------------- one sample
def joint_input(q: np.ndarray) -> np.ndarray:
    """joint_inputs of one posture q (6,) rad: (10,)."""
    return np.concatenate((np.sin(q[1:]), np.cos(q[1:])))


def image_input(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray,
                all_visible: bool) -> np.ndarray:
    """image_inputs of one frame, xy (N, 2), Z (N,) m, visible (N,) bool: (4N,); all_visible
    (the caller's count) takes the path without masking."""
    if all_visible:
        return np.concatenate((xy.reshape(-1), 1.0 / Z, np.ones(len(Z))))
    return image_inputs(xy[None], Z[None], visible[None])[0]


def trans_input(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """trans_inputs of one frame with every mark visible, xy (N, 2), Z (N,) m: (3N,)."""
    return np.concatenate((xy.reshape(-1), 1.0 / Z))
