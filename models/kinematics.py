"""The single PUMA 560 kinematics implementation (camera / flange pose and Jacobians).

Everything that needs forward kinematics or Jacobians (controllers, the training states, ...)
uses :class:`PumaKinematics`. It owns a private, finalized ``MultibodyPlant`` (no SceneGraph)
built from ``models/puma560.urdf`` and one cached context, so the numbers are exactly those of
the simulated plant.

Jacobian convention (visual servoing): ``J_C(q) @ qdot = [v_WC_C; w_WC_C]``, the spatial
velocity of frame C measured in the world W and EXPRESSED IN C, linear part first. (Drake's
``CalcJacobianSpatialVelocity`` orders rows angular first; we reorder.)
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.linalg import lapack

from .puma560 import CAMERA_FRAME, FLANGE_FRAME, add_puma560

__all__ = [
    "PumaKinematics",
    "damped_pinv",
    "manipulability",
    "condition_number",
    "dls_damping",
    "svd_unchecked",
]

_ZERO3 = np.zeros(3)
_LINEAR_FIRST = np.array([3, 4, 5, 0, 1, 2])  # Drake's (w, v) rows -> (v, w)
_GESDD = lapack.dgesdd


class PumaKinematics:
    """Forward kinematics and geometric Jacobians of the PUMA 560 (6 revolute joints, rad).

    Args:
        frame_name: default end-effector frame for :meth:`pose`, :meth:`jacobian` and
            :meth:`pose_and_jacobian`: ``"camera"`` (default) or ``"flange"``; any other frame
            of the model (``"link3"``, ...) is accepted too.

    ``X_WC``/``J_C``/``camera_pose_and_jacobian`` always refer to the camera frame and
    ``X_WF``/``J_F`` to the flange (DH frame 6), whatever ``frame_name`` is.

    Not thread-safe (one cached context); create one instance per thread.
    """

    FRAME_NAMES = (CAMERA_FRAME, FLANGE_FRAME)

    def __init__(self, frame_name: str = CAMERA_FRAME):
        plant = MultibodyPlant(time_step=0.0)
        self._instance = add_puma560(plant)
        plant.Finalize()
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._world = plant.world_frame()
        self._frames: dict[str, object] = {}
        self._q = np.full(plant.num_positions(), np.nan)
        self._joint_limits = np.column_stack(
            [plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()]
        )
        self._joint_limits.setflags(write=False)
        self._frame_name = frame_name
        self._default_frame = self._frame(frame_name)
        self._camera = self._frame(CAMERA_FRAME)
        self._flange = self._frame(FLANGE_FRAME)

    # ------------------------------------------------------------------ properties
    @property
    def frame_name(self) -> str:
        """Default end-effector frame name."""
        return self._frame_name

    @property
    def num_joints(self) -> int:
        return 6

    @property
    def joint_limits(self) -> np.ndarray:
        """(6, 2) array of [lower, upper] joint limits (rad), read from the plant."""
        return self._joint_limits

    def within_limits(self, q, margin: float = 0.0) -> bool:
        """True iff every joint is inside [lower + margin, upper - margin]."""
        q = np.asarray(q, dtype=float)
        lim = self._joint_limits
        return bool(np.all(q >= lim[:, 0] + margin) and np.all(q <= lim[:, 1] - margin))

    # ------------------------------------------------------------------ internals
    def _frame(self, name: str):
        frame = self._frames.get(name)
        if frame is None:
            if not self._plant.HasFrameNamed(name, self._instance):
                raise ValueError(
                    f"unknown frame {name!r}; use one of {', '.join(self.FRAME_NAMES)} "
                    "or a link name (base_link, link1 ... link6)"
                )
            frame = self._plant.GetFrameByName(name, self._instance)
            self._frames[name] = frame
        return frame

    def _set(self, q) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"q must have shape (6,), got {q.shape}")
        if (q != self._q).any():
            self._plant.SetPositions(self._context, q)
            self._q = q.copy()

    def _pose(self, frame) -> np.ndarray:
        return self._plant.CalcRelativeTransform(
            self._context, self._world, frame
        ).GetAsMatrix4()

    def _jacobian(self, frame) -> np.ndarray:
        # Revolute joints only, so v = qdot and kV is the qdot Jacobian.
        Jwv = self._plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, frame, _ZERO3, self._world, frame
        )
        return Jwv[_LINEAR_FIRST]

    # ------------------------------------------------------------------ generic API
    def pose(self, q, frame_name: str | None = None) -> np.ndarray:
        """4x4 pose X_WE of frame ``frame_name`` (default: the instance's frame) in world."""
        frame = self._default_frame if frame_name is None else self._frame(frame_name)
        self._set(q)
        return self._pose(frame)

    def jacobian(self, q, frame_name: str | None = None) -> np.ndarray:
        """(6, 6) geometric Jacobian of frame E, rows [v_WE_E; w_WE_E] (expressed in E)."""
        frame = self._default_frame if frame_name is None else self._frame(frame_name)
        self._set(q)
        return self._jacobian(frame)

    def pose_and_jacobian(self, q, frame_name: str | None = None):
        """``(pose(q, frame_name), jacobian(q, frame_name))`` with a single SetPositions."""
        frame = self._default_frame if frame_name is None else self._frame(frame_name)
        self._set(q)
        return self._pose(frame), self._jacobian(frame)

    # ------------------------------------------------------------------ named shortcuts
    # Four one-line methods of the same shape (set q, read one frame's pose or Jacobian):
    # callers name the frame they want; a frame argument would only move the names to them.
    def X_WC(self, q) -> np.ndarray:
        """Camera pose in world (4x4)."""
        self._set(q)
        return self._pose(self._camera)

    def X_WF(self, q) -> np.ndarray:
        """Flange (DH frame 6) pose in world (4x4)."""
        self._set(q)
        return self._pose(self._flange)

    def J_C(self, q) -> np.ndarray:
        """Camera Jacobian (6, 6): qdot -> [v_WC_C; w_WC_C] (expressed in C, linear first)."""
        self._set(q)
        return self._jacobian(self._camera)

    def J_F(self, q) -> np.ndarray:
        """Flange Jacobian (6, 6): qdot -> [v_WF_F; w_WF_F] (expressed in F, linear first)."""
        self._set(q)
        return self._jacobian(self._flange)

    def camera_pose_and_jacobian(self, q):
        """``(X_WC(q), J_C(q))`` with a single SetPositions."""
        self._set(q)
        return self._pose(self._camera), self._jacobian(self._camera)


# ---------------------------------------------------------------------- helpers
def damped_pinv(J, damping: float) -> np.ndarray:
    """Damped least-squares inverse J^T (J J^T + d^2 I)^-1.

    With ``damping == 0`` this is the Moore-Penrose pseudo-inverse (computed by SVD so that a
    singular J does not raise).
    """
    J = np.asarray(J, dtype=float)
    if damping < 0:
        raise ValueError(f"damping must be >= 0, got {damping}")
    if damping == 0.0:
        return np.linalg.pinv(J)
    A = J @ J.T + (damping * damping) * np.eye(J.shape[0])
    # A is symmetric, so (A^-1 J)^T = J^T A^-1.
    return np.linalg.solve(A, J).T


def manipulability(J) -> float:
    """Yoshikawa manipulability sqrt(det(J J^T)) (= product of the singular values)."""
    s = np.linalg.svd(np.asarray(J, dtype=float), compute_uv=False)
    return float(np.prod(s))


def condition_number(J) -> float:
    """sigma_max / sigma_min of J (``inf`` at a singularity)."""
    s = np.linalg.svd(np.asarray(J, dtype=float), compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0.0 else float("inf")


def dls_damping(sigma_min: float, threshold: float, max_damping: float) -> float:
    """Singularity-robust damping (Nakamura & Hanafusa / Chiaverini).

    d = 0 for sigma_min >= threshold, else d^2 = (1 - (sigma_min/threshold)^2) * max_damping^2,
    i.e. d grows continuously from 0 at the threshold to ``max_damping`` at the singularity.
    """
    if threshold <= 0.0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    if max_damping < 0.0:
        raise ValueError(f"max_damping must be >= 0, got {max_damping}")
    s = abs(float(sigma_min))
    if s >= threshold:
        return 0.0
    return float(max_damping * np.sqrt(1.0 - (s / threshold) ** 2))


def svd_unchecked(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(U, s, Vt) of a finite matrix A (m, n), thin, by LAPACK gesdd without numpy.linalg's
    per-call overhead (numpy's SVD if gesdd does not converge)."""
    U, s, Vt, info = _GESDD(A, compute_uv=1, full_matrices=0)
    if info != 0:
        return np.linalg.svd(A, full_matrices=False)
    return U, s, Vt
