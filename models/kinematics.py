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

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from common.jit import njit

from .puma560 import CAMERA_FRAME, FLANGE_FRAME, add_puma560

__all__ = [
    "PumaKinematics",
    "RevoluteChain",
    "chain_pose_and_jacobian",
    "damped_pinv",
    "manipulability",
    "condition_number",
    "dls_damping",
    "check_damping_parameters",
]

_ZERO3 = np.zeros(3)
_LINEAR_FIRST = np.array([3, 4, 5, 0, 1, 2])  # Drake's (w, v) rows -> (v, w)


class PumaKinematics:
    """Forward kinematics and geometric Jacobians of the PUMA 560 (6 revolute joints, rad).

    Args:
        frame_name: default end-effector frame for :meth:`pose`, :meth:`jacobian` and
            :meth:`pose_and_jacobian`: ``"camera"`` (default) or ``"flange"``; any other frame
            of the model (``"link3"``, ...) is accepted too.

    ``X_WC``/``J_C``/``camera_pose_and_jacobian`` always refer to the camera frame and
    ``X_WF``/``J_F`` to the flange (DH frame 6), whatever ``frame_name`` is. ``J_C`` (the
    per-frame path) is the plant's joint chain in a compiled kernel; the others are the
    plant's own calls; the two agree to rounding (~1e-15).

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
        self._chain = RevoluteChain.of_plant(plant, self._camera, self._context)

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
        """Camera Jacobian (6, 6): qdot -> [v_WC_C; w_WC_C] (expressed in C, linear first).

        The per-frame path: the plant's joint chain (its fixed transforms and axes, read once
        from the plant) in one compiled kernel, chain_pose_and_jacobian; equal to the plant's
        CalcJacobianSpatialVelocity (`jacobian(q, "camera")`) to rounding."""
        q = np.asarray(q, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"q must have shape (6,), got {q.shape}")
        return self._chain.pose_and_jacobian(q)[1]

    def J_F(self, q) -> np.ndarray:
        """Flange Jacobian (6, 6): qdot -> [v_WF_F; w_WF_F] (expressed in F, linear first)."""
        self._set(q)
        return self._jacobian(self._flange)

    def camera_pose_and_jacobian(self, q):
        """``(X_WC(q), J_C(q))``."""
        return self.X_WC(q), self.J_C(q)


# ---------------------------------------------------------------------- the compiled chain
@dataclass(frozen=True, eq=False)
class RevoluteChain:
    """The serial chain world W -> frame E of a plant of six revolute joints, in the form
    chain_pose_and_jacobian takes: T (7, 4, 4), T[0] = X_WF1, T[i] = X_MiF(i+1) (joint i's
    child frame M to joint i+1's parent frame F, rigid: welds only between them), T[6] =
    X_M6E; axes (6, 3), joint i's unit axis in F_i (= in M_i)."""

    T: np.ndarray
    axes: np.ndarray

    @classmethod
    def of_plant(cls, plant: MultibodyPlant, frame, context=None) -> RevoluteChain:
        """The chain of the finalized `plant` to its `frame`, read from the plant (at any q:
        the transforms between consecutive joints do not depend on it)."""
        context = plant.CreateDefaultContext() if context is None else context
        joints = sorted((plant.get_joint(i) for i in plant.GetJointIndices()
                         if plant.get_joint(i).num_positions() > 0),
                        key=lambda j: j.position_start())
        if [j.type_name() for j in joints] != ["revolute"] * 6:
            raise ValueError("the compiled chain needs six revolute joints, got "
                             f"{[j.type_name() for j in joints]}")
        ends = [plant.world_frame()]
        for j in joints:
            ends += [j.frame_on_parent(), j.frame_on_child()]
        ends.append(frame)
        T = np.stack([plant.CalcRelativeTransform(context, ends[2 * i], ends[2 * i + 1])
                      .GetAsMatrix4() for i in range(7)])
        axes = np.stack([j.revolute_axis() for j in joints])
        return cls(np.ascontiguousarray(T), np.ascontiguousarray(axes))

    def pose(self, q: np.ndarray) -> np.ndarray:
        """X_WE (4, 4) at joint positions q (6,) rad (no checks: a NaN in q gives NaNs)."""
        return chain_pose_and_jacobian(self.T, self.axes, q)[0]

    def pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X_WE (4, 4), J_E (6, 6)) at q (6,) rad: chain_pose_and_jacobian."""
        return chain_pose_and_jacobian(self.T, self.axes, q)


@njit
def chain_pose_and_jacobian(T: np.ndarray, axes: np.ndarray, q: np.ndarray):
    """(X_WE (4, 4), J_E (6, 6)) of the serial revolute chain (T, axes) (RevoluteChain) at
    q (6,) rad: X_WE = T0 R1(q1) T1 R2(q2) ... R6(q6) T6 with Ri(qi) the rotation about axis
    a_i by q_i (Eigen's AngleAxis form, as Drake's RevoluteJoint: c I + (1 - c) a a^T +
    s [a]x), and column i of J_E = [R_WE^T (w_i x (p_WE - o_i)); R_WE^T w_i], w_i = R_WFi a_i
    the joint's axis and o_i = p_WFi a point on it, in W (linear rows first, expressed in E).
    """
    X = T[0].copy()
    o = np.empty((6, 3))
    w = np.empty((6, 3))
    R = np.empty((3, 3))
    for i in range(6):
        ax, ay, az = axes[i, 0], axes[i, 1], axes[i, 2]
        c, s = np.cos(q[i]), np.sin(q[i])
        tx, ty, tz = (1.0 - c) * ax, (1.0 - c) * ay, (1.0 - c) * az
        R[0, 0], R[0, 1], R[0, 2] = tx * ax + c, tx * ay - s * az, tx * az + s * ay
        R[1, 0], R[1, 1], R[1, 2] = ty * ax + s * az, ty * ay + c, ty * az - s * ax
        R[2, 0], R[2, 1], R[2, 2] = tz * ax - s * ay, tz * ay + s * ax, tz * az + c
        for r in range(3):
            o[i, r] = X[r, 3]
            w[i, r] = X[r, 0] * ax + X[r, 1] * ay + X[r, 2] * az
            x0, x1, x2 = X[r, 0], X[r, 1], X[r, 2]
            for k in range(3):
                X[r, k] = x0 * R[0, k] + x1 * R[1, k] + x2 * R[2, k]
        X = _compose(X, T[i + 1])
    J = np.empty((6, 6))
    for i in range(6):
        dx, dy, dz = X[0, 3] - o[i, 0], X[1, 3] - o[i, 1], X[2, 3] - o[i, 2]
        vx = w[i, 1] * dz - w[i, 2] * dy
        vy = w[i, 2] * dx - w[i, 0] * dz
        vz = w[i, 0] * dy - w[i, 1] * dx
        for r in range(3):
            J[r, i] = X[0, r] * vx + X[1, r] * vy + X[2, r] * vz
            J[3 + r, i] = X[0, r] * w[i, 0] + X[1, r] * w[i, 1] + X[2, r] * w[i, 2]
    return X, J


@njit
def _compose(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B of two rigid transforms (4, 4) (the last row kept [0 0 0 1])."""
    C = np.empty((4, 4))
    for r in range(3):
        for k in range(4):
            C[r, k] = A[r, 0] * B[0, k] + A[r, 1] * B[1, k] + A[r, 2] * B[2, k]
        C[r, 3] += A[r, 3]
    C[3, 0], C[3, 1], C[3, 2], C[3, 3] = 0.0, 0.0, 0.0, 1.0
    return C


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
    check_damping_parameters(threshold, max_damping)
    s = abs(float(sigma_min))
    if s >= threshold:
        return 0.0
    return float(max_damping * np.sqrt(1.0 - (s / threshold) ** 2))


def check_damping_parameters(threshold: float, max_damping: float) -> None:
    """Refuse a singular-value threshold <= 0 or a max_damping < 0 (dls_damping's rule)."""
    if threshold <= 0.0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    if max_damping < 0.0:
        raise ValueError(f"max_damping must be >= 0, got {max_damping}")

