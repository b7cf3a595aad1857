"""XY/Z-partitioned IBVS (Corke & Hutchinson 2001).

The optical-axis motions get features of their own, in normalized image coordinates:
  theta_z: the angle of the directed segment between two marks (the pair with the longest
           segment in the desired image, among the visible ones), measured from the image's
           x axis towards y; a rotation w_z of the camera turns it at d theta_z/dt = -w_z;
  sigma:   the square root of the area of the visible marks' convex hull; it grows as the
           camera moves forward, d sigma/dt ~ sigma v_z / Z.
Their laws (signs for this project's camera frame: X right, Y down, Z forward):

    w_z = gamma_wz wrap(theta_z - theta_z*),    v_z = gamma_vz ln(sigma* / sigma)

and the other four components come from the point features, with the z part taken out:

    (v_x, v_y, w_x, w_y) = -L_xy^+ (lambda (s - s*) + L_z (v_z, w_z))

L_xy, L_z: the columns (v_x, v_y, w_x, w_y) and (v_z, w_z) of the pixel interaction matrix
(current depths). A large rotation about the optical axis is then a rotation, not a retreat.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from controllers.base import (
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    record_visibility,
)
from controllers.gain_schedule import GainSchedule, normalized_image_error, schedule_or_constant
from controllers.ibvs import IbvsLaw, least_squares
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.interaction import interaction_matrix_unchecked

XY_COLUMNS = [0, 1, 3, 4]  # v_x, v_y, w_x, w_y
Z_COLUMNS = [2, 5]  # v_z, w_z


def wrap_angle(a: float) -> float:
    """a (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def segment_angle(xy: np.ndarray, i: int, j: int) -> float:
    """Angle (rad) of the segment from mark i to mark j, xy (N, 2) normalized coordinates."""
    d = xy[j] - xy[i]
    return math.atan2(float(d[1]), float(d[0]))


def hull_sigma(xy: np.ndarray) -> float:
    """sqrt(area of the convex hull of xy (M, 2)), normalized units; 0 if the hull is flat."""
    try:
        return math.sqrt(ConvexHull(xy).volume)
    except QhullError:
        return 0.0


def longest_pair(xy_desired: np.ndarray, visible: np.ndarray) -> tuple[int, int] | None:
    """The visible pair (i < j) with the longest segment in the desired image, or None."""
    idx = np.flatnonzero(visible).tolist()
    best, best_d = None, 0.0
    for i, j in itertools.combinations(idx, 2):
        d = float(np.linalg.norm(xy_desired[j] - xy_desired[i]))
        if d > best_d:
            best, best_d = (i, j), d
    return best


def z_twist(theta: float, theta_desired: float, sigma: float, sigma_desired: float,
            rotation_gain: float, translation_gain: float) -> np.ndarray:
    """(v_z m/s, w_z rad/s) of the partitioned law (Z in m enters through the gains' units)."""
    return np.array([translation_gain * math.log(sigma_desired / sigma),
                     rotation_gain * wrap_angle(theta - theta_desired)])


def partitioned_twist(
    L: np.ndarray, e: np.ndarray, V_z: np.ndarray, gain: float,
    M_xy: np.ndarray | None = None,
) -> np.ndarray:
    """V_C (6,) from the pixel interaction matrix L (2M, 6), the pixel error e (2M,), the z
    twist V_z = (v_z, w_z) and the gain lambda (1/s); M_xy (4, 2M): the map applied to the
    compensated error lambda e + L_z V_z (None: L_xy^+ by least squares; a network taught by
    this law passes its own)."""
    L_xy, L_z = L[:, XY_COLUMNS], L[:, Z_COLUMNS]
    r = gain * e + L_z @ V_z
    V = np.empty(6)
    V[XY_COLUMNS] = -(least_squares(L_xy, r) if M_xy is None else M_xy @ r)
    V[Z_COLUMNS] = V_z
    return V


class PartitionedLaw:
    """Partitioned IBVS for the PUMA's eye-in-hand camera (a controllers.base.ServoLaw).

    gain: lambda of the four xy components (1/s; an adaptive schedule replaces it by
    lambda(||e||_inf) of the normalized image error); rotation_gain gamma_wz (1/s),
    translation_gain gamma_vz (m/s per unit of ln sigma). Joint rates as IBVS's.
    """

    name = "partitioned"
    # The inverse maps the law applies (controllers.ann): J_C^-1 and L_xy^+, the pseudo-inverse
    # of the visible marks' (v_x, v_y, w_x, w_y) interaction columns (xy).
    inverse_maps = ("joint", "xy")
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
        rotation_gain: float = 4.0,
        translation_gain: float = 2.0,
        gain_schedule: GainSchedule | None = None,
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
    ) -> None:
        for key, v in (("gain", gain), ("rotation_gain", rotation_gain),
                       ("translation_gain", translation_gain)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PartitionedLaw: {key} must be > 0, got {v}")
        self.camera = camera
        self.period_s = float(period_s)
        self.rotation_gain = float(rotation_gain)
        self.translation_gain = float(translation_gain)
        self.schedule = schedule_or_constant(gain_schedule, gain)
        self.joints = IbvsLaw(camera, kinematics, Z_desired, period_s, gain=gain,
                              sigma_threshold=sigma_threshold, max_damping=max_damping)

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def twist(self, obs: Observation, diag: np.ndarray, xy_map=None) -> np.ndarray | None:
        """The camera twist (6,), or None when fewer than 3 marks are visible.
        xy_map(obs) -> (4, 2M): the L_xy^+ to apply to the visible marks' pixel rows (None:
        the analytic least squares)."""
        n_vis = record_visibility(diag, obs)
        if n_vis < self.min_points:
            add_fault(diag, Fault.TARGET_LOST)
            return None
        m = obs.visible
        xy = self.camera.to_normalized_unchecked(obs.uv)
        xy_d = self.camera.to_normalized_unchecked(obs.uv_desired)
        i, j = longest_pair(xy_d, m)
        sigma, sigma_d = hull_sigma(xy[m]), hull_sigma(xy_d[m])
        if sigma <= 0.0 or sigma_d <= 0.0:
            add_fault(diag, Fault.POSE_UNAVAILABLE)  # the visible marks are collinear
            return None
        V_z = z_twist(segment_angle(xy, i, j), segment_angle(xy_d, i, j), sigma, sigma_d,
                      self.rotation_gain, self.translation_gain)
        uv, uv_d = obs.uv[m], obs.uv_desired[m]
        c = self.camera
        L = interaction_matrix_unchecked(uv, obs.Z[m], c.fx, c.fy, c.cx, c.cy)
        gain = self.schedule(normalized_image_error(uv, uv_d, c.fx, c.fy))
        M_xy = None if xy_map is None else xy_map(obs)
        return partitioned_twist(L, (uv - uv_d).reshape(-1), V_z, gain, M_xy)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V_C = self.twist(obs, diag)
        qdot = self.joints.to_joint_rates(obs, V_C, diag)
        return Command(qdot=qdot, memory=memory, diagnostics=diag)
