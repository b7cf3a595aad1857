"""2 1/2-D visual servoing (Malis, Chaumette & Boudet 1999).

Features: the rotation theta u of R_CdC, measured by decomposing the Euclidean homography of
the virtual plane through three marks between the current and the desired view
(vision.homography; the plane's normal is known from the desired view), and the extended
image coordinates of one reference mark, e_t = (x - x*, y - y*, log(Z / Z*)) (normalized
coordinates, log depth ratio). With the point's interaction matrix split as
de_t/dt = L_v v + L_w w (Z the reference mark's current depth),

    w_C = -lambda theta u,       v_C = -lambda L_v^-1 (e_t - L_w theta u)

so theta u and e_t both decay exponentially: the reference mark moves on a straight image
line, the rotation is decoupled from the image. The plane is the visible triple with the
largest triangle in the desired image (normalized coordinates); the reference mark is the
visible mark nearest the desired image's centroid. Depths are the Observation's.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from controllers.base import (
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    record_visibility,
)
from controllers.gain_schedule import GainSchedule, schedule_or_constant
from controllers.ibvs import IbvsLaw
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.errors import VisionError
from vision.homography import (
    decompose_homography_known_normal,
    plane_through,
    virtual_plane_homography,
)
from vision.transforms import axis_angle_from_rotation


def extended_point_jacobians(x: float, y: float, Z: float) -> tuple[np.ndarray, np.ndarray]:
    """(L_v (3, 3), L_w (3, 3)) of (x, y, log Z) for a point at normalized (x, y), depth Z m:
    d/dt (x, y, log Z) = L_v v_C + L_w w_C (C: X right, Y down, Z forward)."""
    L_v = np.array([[-1.0, 0.0, x], [0.0, -1.0, y], [0.0, 0.0, -1.0]]) / Z
    L_w = np.array([[x * y, -(1.0 + x * x), y], [1.0 + y * y, -x * y, -x], [-y, x, 0.0]])
    return L_v, L_w


def point_translation_inverse(x: float, y: float, Z: float) -> np.ndarray:
    """L_v^-1 (3, 3) of extended_point_jacobians' L_v, in closed form (Z in m)."""
    return Z * np.array([[-1.0, 0.0, -x], [0.0, -1.0, -y], [0.0, 0.0, -1.0]])


def ibvs2half_twist(
    xy: np.ndarray, xy_desired: np.ndarray, Z: float, Z_desired: float,
    theta_u: np.ndarray, gain: float, L_v_inv: np.ndarray | None = None,
) -> np.ndarray:
    """V_C (6,) (v m/s, w rad/s in C) for the reference mark at normalized xy (2,) (desired
    xy_desired), depths Z, Z_desired m, and theta u (3,) rad of R_CdC; L_v_inv (3, 3): the
    map applied to the compensated error e_t - L_w theta u (None: point_translation_inverse,
    the analytic one; a network taught by this law passes its own)."""
    x, y = float(xy[0]), float(xy[1])
    e_t = np.array([x - xy_desired[0], y - xy_desired[1], math.log(Z / Z_desired)])
    _, L_w = extended_point_jacobians(x, y, Z)
    if L_v_inv is None:
        L_v_inv = point_translation_inverse(x, y, Z)
    theta_u = np.asarray(theta_u, dtype=float)
    v = -gain * (L_v_inv @ (e_t - L_w @ theta_u))
    return np.concatenate([v, -gain * theta_u])


def rotation_from_virtual_plane(
    xy: np.ndarray, xy_desired: np.ndarray, Z: np.ndarray, Z_desired: np.ndarray,
) -> np.ndarray:
    """theta u (3,) rad of R_CdC from three marks: normalized xy, xy_desired (3, 2), depths
    Z, Z_desired (3,) m (vision.homography). Raises VisionError on a degenerate triple."""
    P_d = np.column_stack([xy_desired, np.ones(3)]) * np.asarray(Z_desired, float)[:, None]
    n, d = plane_through(P_d)
    H = virtual_plane_homography(xy_desired, xy, np.asarray(Z, float) / Z_desired)
    R_CCd, _ = decompose_homography_known_normal(H, n, d)
    return axis_angle_from_rotation(R_CCd.T)


def plane_triple(xy_desired: np.ndarray, visible: np.ndarray) -> tuple[int, int, int] | None:
    """The visible triple (indices) with the largest desired-image triangle, or None."""
    idx = np.flatnonzero(visible)
    best, best_area = None, 0.0
    for i, j, k in itertools.combinations(idx.tolist(), 3):
        a, b = xy_desired[j] - xy_desired[i], xy_desired[k] - xy_desired[i]
        area = abs(a[0] * b[1] - a[1] * b[0])
        if area > best_area:
            best, best_area = (i, j, k), area
    return best


def reference_mark(xy_desired: np.ndarray, visible: np.ndarray) -> int:
    """The visible mark nearest the centroid of all marks in the desired image."""
    c = xy_desired.mean(axis=0)
    d = np.linalg.norm(xy_desired - c, axis=1)
    d[~np.asarray(visible, bool)] = np.inf
    return int(np.argmin(d))


class Ibvs2HalfLaw:
    """2 1/2-D visual servoing for the PUMA's eye-in-hand camera (a controllers.base.ServoLaw).

    camera: the intrinsics the controller believes; Z_desired (N,) m the marks' depths at
    the goal; gain (1/s). The twist goes to joint rates as IBVS's does.
    """

    name = "ibvs2half"
    # The inverse maps the law applies (controllers.ann): J_C^-1 and L_v^-1 of the reference
    # mark's extended coordinates (point: (x, y, Z) -> 3 x 3).
    inverse_maps = ("joint", "point")
    needs_fundamental = False  # never reads F: the loop estimates none
    needs_pose_error = False  # nor the ground-truth pose error
    min_points = 3

    def __init__(
        self,
        camera: PinholeCamera,
        kinematics: PumaKinematics,
        Z_desired: np.ndarray,
        period_s: float,
        gain: float = 4.0,
        gain_schedule: GainSchedule | None = None,
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
    ) -> None:
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"Ibvs2HalfLaw: gain must be > 0, got {gain}")
        self.camera = camera
        self.Z_desired = np.asarray(Z_desired, dtype=float)
        self.period_s = float(period_s)
        self.schedule = schedule_or_constant(gain_schedule, gain)
        self.joints = IbvsLaw(camera, kinematics, Z_desired, period_s, gain=gain,
                              sigma_threshold=sigma_threshold, max_damping=max_damping)

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def twist(self, obs: Observation, diag: np.ndarray,
              point_map=None) -> np.ndarray | None:
        """The camera twist (6,), or None (too few marks, or a degenerate plane).
        point_map(x, y, Z) -> (3, 3): the L_v^-1 to apply (None: the analytic one)."""
        n_vis = record_visibility(diag, obs)
        if n_vis < self.min_points:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        xy = self.camera.to_normalized_unchecked(obs.uv)
        xy_d = self.camera.to_normalized_unchecked(obs.uv_desired)
        tri = plane_triple(xy_d, obs.visible)
        if tri is None:
            add_fault(diag, Fault.POSE_UNAVAILABLE)
            return None
        t = list(tri)
        try:
            theta_u = rotation_from_virtual_plane(xy[t], xy_d[t], obs.Z[t], self.Z_desired[t])
        except VisionError:
            add_fault(diag, Fault.POSE_UNAVAILABLE)
            return None
        r = reference_mark(xy_d, obs.visible)
        e = np.concatenate([xy[r] - xy_d[r], [math.log(obs.Z[r] / self.Z_desired[r])], theta_u])
        L_v_inv = None if point_map is None else point_map(float(xy[r, 0]), float(xy[r, 1]),
                                                            float(obs.Z[r]))
        return ibvs2half_twist(xy[r], xy_d[r], float(obs.Z[r]), float(self.Z_desired[r]),
                               theta_u, self.schedule(e), L_v_inv)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V_C = self.twist(obs, diag)
        qdot = self.joints.to_joint_rates(obs, V_C, diag)
        return Command(qdot=qdot, memory=memory, diagnostics=diag)
