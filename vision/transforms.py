"""Rigid transforms in Drake's monogram notation.

``X_AB`` is a 4x4 homogeneous pose of frame B measured in frame A, ``R_AB`` its rotation,
``p_AB`` its translation (m), and ``p_AP = X_AB @ p_BP`` maps a point P from frame B to A.
All functions accept a leading batch shape ``...`` unless stated otherwise. Angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from vision._checks import as_array, finite_result, homogeneous
from vision.errors import VisionError

__all__ = [
    "homogeneous",
    "skew",
    "make_pose",
    "invert_pose",
    "transform_points",
    "rotation_from_rpy",
    "rpy_from_rotation",
    "axis_angle_from_rotation",
    "rotation_from_axis_angle",
    "is_rotation",
]

_ROTATION_TOL = 1e-6


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(w) @ v == cross(w, v)``. (..., 3) -> (..., 3, 3)."""
    w = as_array(w, "w", tail=(3,))
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1] = -w[..., 2]
    S[..., 0, 2] = w[..., 1]
    S[..., 1, 0] = w[..., 2]
    S[..., 1, 2] = -w[..., 0]
    S[..., 2, 0] = -w[..., 1]
    S[..., 2, 1] = w[..., 0]
    return S


def _vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`skew` applied to ``S - S^T`` halves: returns (S - S^T)^vee / 2."""
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def is_rotation(R: np.ndarray, tol: float = 1e-9) -> np.ndarray | bool:
    """True where ``R`` (..., 3, 3) is orthonormal (max |R^T R - I| <= tol) with det +1.

    Returns a bool for a single matrix, else a bool array of the batch shape. Non-finite or
    wrongly shaped input gives False rather than raising.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        return False
    finite = np.all(np.isfinite(R), axis=(-2, -1))
    Rs = np.where(finite[..., None, None], R, 0.0)
    err = np.max(np.abs(np.swapaxes(Rs, -1, -2) @ Rs - np.eye(3)), axis=(-2, -1))
    ok = finite & (err <= tol) & (np.linalg.det(Rs) > 0)
    return bool(ok) if ok.ndim == 0 else ok


def _check_rotation(R: np.ndarray, name: str, tol: float = _ROTATION_TOL) -> None:
    ok = np.asarray(is_rotation(R, tol))
    if not np.all(ok):
        raise VisionError(f"{name}: not a rotation matrix (orthonormal, det +1) to tol {tol}")


def make_pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Homogeneous pose X_AB (..., 4, 4) from rotation R_AB (..., 3, 3) and p_AB (..., 3) in m."""
    R = as_array(R, "R", tail=(3, 3))
    p = as_array(p, "p", tail=(3,))
    _check_rotation(R, "R")
    batch = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    X = np.zeros(batch + (4, 4))
    X[..., :3, :3] = R
    X[..., :3, 3] = p
    X[..., 3, 3] = 1.0
    return X


def check_pose(X: np.ndarray, name: str) -> np.ndarray:
    """Validate a homogeneous pose (..., 4, 4): finite, last row [0 0 0 1], rotation block."""
    X = as_array(X, name, tail=(4, 4))
    if not np.allclose(X[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-12, rtol=0.0):
        raise VisionError(f"{name}: last row of a homogeneous pose must be [0, 0, 0, 1]")
    _check_rotation(X[..., :3, :3], f"{name}[:3, :3]")
    return X


def invert_pose(X: np.ndarray) -> np.ndarray:
    """X_BA from X_AB (..., 4, 4): R_BA = R_AB^T, p_BA = -R_AB^T p_AB."""
    X = check_pose(X, "X")
    Rt = np.swapaxes(X[..., :3, :3], -1, -2)
    out = np.zeros_like(X)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, X[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(X_AB: np.ndarray, p_BP: np.ndarray) -> np.ndarray:
    """p_AP = R_AB p_BP + p_AB.

    Shapes: ``X_AB`` (4, 4) with ``p_BP`` (..., 3); or a batch ``X_AB`` (..., 4, 4) with
    ``p_BP`` (..., N, 3) (same leading shape, broadcastable). Returns p_AP like ``p_BP``.
    """
    X_AB = check_pose(X_AB, "X_AB")
    p_BP = as_array(p_BP, "p_BP", tail=(3,))
    R, t = X_AB[..., :3, :3], X_AB[..., :3, 3]
    if X_AB.ndim == 2:
        return p_BP @ R.T + t
    if p_BP.ndim != X_AB.ndim:
        raise VisionError(
            f"p_BP: with a batch of poses X_AB {X_AB.shape} expected shape (..., N, 3) with "
            f"{X_AB.ndim - 2} leading dim(s), got {p_BP.shape}"
        )
    return p_BP @ np.swapaxes(R, -1, -2) + t[..., None, :]


def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def rotation_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (Drake's RollPitchYaw). rpy (..., 3) rad -> (..., 3, 3)."""
    rpy = as_array(rpy, "rpy", tail=(3,))
    return _rz(rpy[..., 2]) @ _ry(rpy[..., 1]) @ _rx(rpy[..., 0])


def rpy_from_rotation(R: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw (..., 3) with pitch in [-pi/2, pi/2], inverse of :func:`rotation_from_rpy`.

    At gimbal lock (|pitch| = pi/2) only roll -/+ yaw is defined; yaw is then set to 0.
    """
    R = as_array(R, "R", tail=(3, 3))
    _check_rotation(R, "R")
    cp = np.hypot(R[..., 0, 0], R[..., 1, 0])
    pitch = np.arctan2(-R[..., 2, 0], cp)
    lock = cp < 1e-10
    roll_free = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw_free = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    # Gimbal lock, yaw = 0: R[0,1] = sin(pitch) sin(roll), R[1,1] = cos(roll).
    roll_lock = np.arctan2(np.sign(-R[..., 2, 0]) * R[..., 0, 1], R[..., 1, 1])
    roll = np.where(lock, roll_lock, roll_free)
    yaw = np.where(lock, 0.0, yaw_free)
    return np.stack([roll, pitch, yaw], axis=-1)


def rotation_from_axis_angle(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector w = theta * axis (..., 3) rad -> R (..., 3, 3). Exact at 0."""
    w = as_array(w, "w", tail=(3,))
    theta = finite_result(np.linalg.norm(w, axis=-1), "rotation_from_axis_angle: |w|")
    a = np.sinc(theta / np.pi)  # sin(t)/t
    b = 0.5 * np.sinc(theta / (2.0 * np.pi)) ** 2  # (1 - cos t)/t^2
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def axis_angle_from_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) = theta * axis with theta in [0, pi] from R (..., 3, 3).

    Uses the antisymmetric part for theta <= pi/2 (exact near 0) and the symmetric part
    (1 - cos theta) a a^T for theta > pi/2 (exact near pi, where either sign is valid).
    """
    R = as_array(R, "R", tail=(3, 3))
    _check_rotation(R, "R")
    vee = _vee(R)  # sin(theta) * axis
    s = np.linalg.norm(vee, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(s, c)
    w_small = vee / np.sinc(theta / np.pi)[..., None]
    # Large angles: B = (R + R^T)/2 - cos(theta) I = (1 - cos theta) a a^T.
    B = 0.5 * (R + np.swapaxes(R, -1, -2)) - c[..., None, None] * np.eye(3)
    diag = np.diagonal(B, axis1=-2, axis2=-1)
    i = np.argmax(diag, axis=-1)
    col = np.take_along_axis(B, i[..., None, None], axis=-1)[..., 0]
    norm = np.linalg.norm(col, axis=-1)
    axis = col / np.where(norm > 0, norm, 1.0)[..., None]
    sign = np.where(np.einsum("...i,...i->...", axis, vee) < 0, -1.0, 1.0)
    w_large = axis * (sign * theta)[..., None]
    return np.where((theta > 0.5 * np.pi)[..., None], w_large, w_small)


def axis_angle_unchecked(R: np.ndarray) -> list[float]:
    """axis_angle_from_rotation for one rotation R (3, 3) known to be valid (the per-frame
    path), in scalar arithmetic: [wx, wy, wz] rad, the same two branches."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    vx, vy, vz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(math.sqrt(vx * vx + vy * vy + vz * vz), c)
    if theta <= 0.5 * math.pi:
        k = theta / math.sin(theta) if theta > 0.0 else 1.0
        return [vx * k, vy * k, vz * k]
    d = (r00 - c, r11 - c, r22 - c)
    i = d.index(max(d))
    col = ((d[0], 0.5 * (r10 + r01), 0.5 * (r20 + r02)),
           (0.5 * (r01 + r10), d[1], 0.5 * (r21 + r12)),
           (0.5 * (r02 + r20), 0.5 * (r12 + r21), d[2]))[i]
    n = math.sqrt(col[0] ** 2 + col[1] ** 2 + col[2] ** 2)
    n = n if n > 0.0 else 1.0
    k = theta / n if col[0] * vx + col[1] * vy + col[2] * vz >= 0.0 else -theta / n
    return [col[0] * k, col[1] * k, col[2] * k]


def camera_pose_error(X_WC: np.ndarray, X_WCd: np.ndarray) -> np.ndarray:
    """[p_CdC expressed in C (3) m, theta*u of R_CdC (3) rad] from two 4x4 poses.

    The 6-D error of camera C against its desired pose Cd (the chapter's Fig. 12). Checks
    the relative rotation; camera_pose_error_unchecked is the per-frame kernel.
    """
    R_WC, R_WCd = X_WC[:3, :3], X_WCd[:3, :3]
    p_CdC_C = R_WC.T @ (X_WC[:3, 3] - X_WCd[:3, 3])
    return np.concatenate([p_CdC_C, axis_angle_from_rotation(R_WCd.T @ R_WC)])


def camera_pose_error_unchecked(X_WC: np.ndarray, X_WCd: np.ndarray) -> np.ndarray:
    """camera_pose_error for valid 4x4 poses (the per-frame path)."""
    R_WC = X_WC[:3, :3]
    p_CdC_C = R_WC.T @ (X_WC[:3, 3] - X_WCd[:3, 3])
    return np.array([*p_CdC_C.tolist(), *axis_angle_unchecked(X_WCd[:3, :3].T @ R_WC)])
