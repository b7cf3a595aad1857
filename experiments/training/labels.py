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

TRANS_COLUMNS = (0, 1, 2)  # v of (v, w): RIVES phase 2's L_v
XY_COLUMNS = (0, 1, 3, 4)  # v_x, v_y, w_x, w_y: partitioned IBVS's L_xy


def image_gain_labels(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray, fx: float,
                      fy: float, columns: tuple[int, ...] | None = None) -> np.ndarray:
    """pinv(L_px) diag(fx, fy, ...) (B, 6 or len(columns), 2N): IBVS's map from the
    normalized error of the visible marks to the camera twist (L_px = the pixel interaction
    matrix at depths Z); columns: pinv of those columns of L_px only (TRANS_COLUMNS: RIVES
    phase 2's L_v; XY_COLUMNS: partitioned IBVS's L_xy). Hidden marks get
    zero rows in L, hence zero columns in the result, set as exact zeros (the SVD leaves
    rounding-level values there that differ between CPUs)."""
    xy = np.asarray(xy).reshape(len(xy), -1, 2)
    B, N = xy.shape[:2]
    m = np.asarray(visible, bool).reshape(B, N)
    Zs = np.where(m, np.asarray(Z).reshape(B, N), 1.0)
    D = np.tile([fx, fy], N)
    L = interaction_matrix_normalized(xy, Zs) * D[None, :, None]
    cols = np.repeat(m, 2, axis=1)
    L = L * cols[:, :, None]
    if columns is not None:
        L = L[:, :, list(columns)]
    return np.linalg.pinv(L) * D[None, None, :] * cols[:, None, :]


def point_gain_labels(x: np.ndarray) -> np.ndarray:
    """L_v^-1 (B, 3, 3) of the extended coordinates (x, y, log Z) of one mark at inputs x
    (B, 3) = (x, y, Z m) (controllers.ibvs2half, 2 1/2-D's translation map)."""
    from controllers.ibvs2half import point_translation_inverse

    return np.stack([point_translation_inverse(*row) for row in np.asarray(x)])


def joint_gain_labels(kin: PumaKinematics, q: np.ndarray, sigma_threshold: float,
                      max_damping: float) -> np.ndarray:
    """The teacher's DLS inverse of J_C(q) (B, 6, 6) (controllers.joint_mapping)."""
    out = np.empty((len(q), 6, 6))
    for i, qi in enumerate(np.asarray(q)):
        J = kin.J_C(qi)
        s = np.linalg.svd(J, compute_uv=False)
        out[i] = damped_pinv(J, dls_damping(float(s[-1]), sigma_threshold, max_damping))
    return out
