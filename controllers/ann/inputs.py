"""The gain networks' inputs (controllers.ann.network), from one frame or a batch.

Image quantities are normalized image coordinates x = K^-1 [u v 1] of the controller's
camera (camera frame C: X right, Y down), stacked per mark (x1, y1, x2, y2, ...):

    joint   (B, 10)  sin q2..q6, cos q2..q6 (rad); or (B, 8) sin q2..q5, cos q2..q5 when the
                     wrist roll q6 is applied analytically (wrist_roll_map)
    image   (B, 4N)  s (2N, zero where hidden), 1/Z (N, 1/m, zero where hidden), mask (N)
    trans   (B, 3N)  s (2N), 1/Z (N, 1/m), every mark visible
    xy      (B, 4N)  as image (partitioned IBVS's L_xy^+)
    point   (B, 3)   x, y, Z (m) of one mark (2 1/2-D's reference mark)

The batch builders take (B, ...) arrays (training, evaluation); the law's per-frame path
calls the one-sample builders below them, the same layout without the batch reshapes.
"""

from __future__ import annotations

import numpy as np

from common.jit import njit


def joint_inputs(q: np.ndarray, roll_analytic: bool = False) -> np.ndarray:
    """(B, 10): [sin q2..q6, cos q2..q6]; roll_analytic: (B, 8) [sin q2..q5, cos q2..q5].
    J_C expressed in the camera frame does not depend on q1 (a base rotation moves the whole
    arm rigidly; tested), and its entries are polynomials in the sines and cosines of the
    others; its dependence on q6 is the exact factor of wrist_roll_map."""
    q = np.atleast_2d(np.asarray(q, float))
    a = q[:, 1:5] if roll_analytic else q[:, 1:]
    return np.concatenate([np.sin(a), np.cos(a)], axis=1)


def _adjoint(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Ad of the transform (R, p) on twists (v, w), linear first (6, 6)."""
    px = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R
    A[:3, 3:] = px @ R
    return A


def wrist_roll_map(X_FC: np.ndarray, q6: float) -> np.ndarray:
    """G(q6)^-1 (6, 6), with J_C(q) = G(q6) J_C(q with q6 = 0) exactly (tested).

    The flange F (DH frame 6) turns about its z axis by q6 with the origin fixed, and the
    camera C is rigid on it (X_FC, 4x4): G(q6) = Ad(X_CF) Ad(Rz(-q6)) Ad(X_FC), a frame change
    of the camera twist (v, w), not a Jacobian inverse. So J_C(q)^-1 = N(q2..q5) G(q6)^-1 with
    N = J_C(q2..q5, q6 = 0)^-1: the joint network learns N and the law applies this factor.
    One call; the per-frame path keeps a WristRollMap (the same arithmetic)."""
    return WristRollMap(X_FC)(q6)


class WristRollMap:
    """wrist_roll_map for one camera mount X_FC (4x4): its two constant adjoints Ad(X_FC) and
    Ad(X_CF) are made once, so a call (q6 rad -> G(q6)^-1 (6, 6)) forms only the roll's
    block-diagonal adjoint and two 6x6 products."""

    def __init__(self, X_FC: np.ndarray) -> None:
        R, p = X_FC[:3, :3], X_FC[:3, 3]
        self.A_FC = _adjoint(R, p)
        self.A_CF = _adjoint(R.T, -R.T @ p)

    def __call__(self, q6: float) -> np.ndarray:
        return roll_adjoint(self.A_CF, self.A_FC, float(q6))


@njit
def roll_adjoint(A_CF: np.ndarray, A_FC: np.ndarray, q6: float) -> np.ndarray:
    """A_CF Ad(Rz(q6)) A_FC (6, 6), Ad(Rz(q6)) = diag(Rz, Rz) about the flange origin:
    (A_CF Ad)[:, j] mixes columns j and j + 1 of A_CF in each 3-block (c, -s / s, c), then
    the product with A_FC."""
    c, s = np.cos(q6), np.sin(q6)
    B = np.empty((6, 6))  # A_CF @ Ad(Rz)
    for r in range(6):
        for b in (0, 3):
            x0, x1 = A_CF[r, b], A_CF[r, b + 1]
            B[r, b] = x0 * c + x1 * s
            B[r, b + 1] = -x0 * s + x1 * c
            B[r, b + 2] = A_CF[r, b + 2]
    return matmul_6x6(B, A_FC)


@njit
def matmul_6x6(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B of two (6, 6) arrays, the sums in index order (no BLAS call in a kernel)."""
    C = np.empty((6, 6))
    for r in range(6):
        for k in range(6):
            acc = 0.0
            for j in range(6):
                acc += A[r, j] * B[j, k]
            C[r, k] = acc
    return C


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


def point_inputs(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(B, 3): [x, y, Z] of one mark per row, xy (B, 2) normalized, Z (B,) m."""
    return np.column_stack([np.asarray(xy, float).reshape(-1, 2), np.asarray(Z, float)])


# ----------------------------------------------------------------------------- one sample
def joint_input(q: np.ndarray, roll_analytic: bool = False) -> np.ndarray:
    """joint_inputs of one posture q (6,) rad: (10,), or (8,) with roll_analytic. One
    compiled kernel (sin_cos)."""
    return sin_cos(np.asarray(q, dtype=float), 5 if roll_analytic else 6)


@njit
def sin_cos(q: np.ndarray, stop: int) -> np.ndarray:
    """[sin q[1:stop], cos q[1:stop]] (2 (stop - 1),)."""
    n = stop - 1
    out = np.empty(2 * n)
    for i in range(n):
        out[i] = np.sin(q[1 + i])
        out[n + i] = np.cos(q[1 + i])
    return out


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
