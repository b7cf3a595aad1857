"""The analytic labels of the gain networks (controllers.ann.network).

Every label is an analytic function of its network's own input: the teacher's DLS inverse of
J_C(q), and the pinv of the interaction matrix of the visible marks (vision.interaction) or
of its translational block (RIVES phase 2). So no DAgger is needed: the inputs are states
visited by the teacher (with jittered copies) and uniform postures in the joint box.
"""

from __future__ import annotations

import numpy as np

from models.kinematics import PumaKinematics, damped_pinv, dls_damping
from vision.interaction import interaction_matrix_normalized


def image_gain_labels(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray, fx: float,
                      fy: float, translation_only: bool = False) -> np.ndarray:
    """pinv(L_px) diag(fx, fy, ...) (B, 6 or 3, 2N): IBVS's map from the normalized error of
    the visible marks to the camera twist (L_px = the pixel interaction matrix at depths Z);
    translation_only: pinv of its translational block L_v (RIVES phase 2). Hidden marks get
    zero rows in L, hence zero columns in the result, set as exact zeros (the SVD leaves
    rounding-level values there that differ between CPUs)."""
    xy = np.asarray(xy, float).reshape(len(xy), -1, 2)
    B, N = xy.shape[:2]
    m = np.asarray(visible, bool).reshape(B, N)
    Zs = np.where(m, np.asarray(Z, float).reshape(B, N), 1.0)
    D = np.tile([fx, fy], N)
    L = interaction_matrix_normalized(xy, Zs) * D[None, :, None]
    cols = np.repeat(m, 2, axis=1)
    L = L * cols[:, :, None]
    if translation_only:
        L = L[:, :, :3]
    return np.linalg.pinv(L) * D[None, None, :] * cols[:, None, :]


def joint_gain_labels(kin: PumaKinematics, q: np.ndarray, sigma_threshold: float,
                      max_damping: float) -> np.ndarray:
    """The teacher's DLS inverse of J_C(q) (B, 6, 6) (controllers.joint_mapping)."""
    out = np.empty((len(q), 6, 6))
    for i, qi in enumerate(np.asarray(q, float)):
        J = kin.J_C(qi)
        s = np.linalg.svd(J, compute_uv=False)
        out[i] = damped_pinv(J, dls_damping(float(s[-1]), sigma_threshold, max_damping))
    return out
