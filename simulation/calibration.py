"""Calibration in the loop (chapter Section 2.1, Eq. 17-23): the arm's camera views a rig.

The rig is two orthogonal planes of marks (a concave corner, each plane a grid) placed in
front of the desired camera pose of the scenario (its corner `calibration.rig_distance_m`
along the optical axis, the planes at +-45 deg to it). From K random arm postures near
task.desired_q the camera (the true intrinsics, Drake's X right / Y down / Z forward) sees
the rig's marks p_WP; pixels get seeded Gaussian noise. Each view gives a projection matrix
M ~ K [R_CW | p_CW] (vision.calibration.estimate_projection_matrix, method lsq: m34 = 1 and
least squares, Eq. 20-23; or dlt), decomposed into intrinsics and the camera pose.

`calibrated_camera(scenario)` returns the median of the views' intrinsics, deterministic from
the scenario's seed; a scenario with controller.intrinsics: calibrated servoes on it. The
`run.py calibrate` study (experiments.calibrate) reports these views against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import seeds
from models.kinematics import PumaKinematics
from simulation.scenario import Scenario, ScenarioError, true_camera
from vision.calibration import (
    decompose_projection_matrix,
    estimate_projection_matrix,
    reprojection_error,
)
from vision.camera import PinholeCamera
from vision.transforms import axis_angle_from_rotation, make_pose, transform_points

POSE_SPREAD_RAD = np.array([0.05, 0.05, 0.05, 0.10, 0.10, 0.20])  # half-widths around q_d
CAL_STREAM = seeds.CALIBRATION_STREAM  # rng stream tag: default_rng([seed, CAL_STREAM])
MAX_DRAWS = 200
INTRINSICS = ("fx", "fy", "cx", "cy")


def rig_points(grid: int = 6, spacing_m: float = 0.025) -> np.ndarray:
    """Marks p_RP (2 grid^2, 3) m of the rig in its frame R.

    R: origin at the corner, z up along the line where the planes meet, the planes spanned
    by (x, z) and (y, z). Marks at x (or y) = spacing * (1..grid), z = spacing * (i - (grid-1)/2).
    """
    a = spacing_m * np.arange(1, grid + 1)
    z = spacing_m * (np.arange(grid) - 0.5 * (grid - 1))
    A, Zg = np.meshgrid(a, z, indexing="ij")
    plane_x = np.column_stack([A.ravel(), np.zeros(A.size), Zg.ravel()])
    plane_y = np.column_stack([np.zeros(A.size), A.ravel(), Zg.ravel()])
    return np.vstack([plane_x, plane_y])


def rig_pose_in_camera(distance_m: float) -> np.ndarray:
    """X_CR (4x4): the rig's corner distance_m ahead of camera C, its planes facing C.

    The rig's z axis is C's -y (up in the image); its x and y axes point back toward the
    camera at 45 deg to the right and to the left of the optical axis.
    """
    s = np.sqrt(0.5)
    x_R = np.array([s, 0.0, -s])
    y_R = np.array([-s, 0.0, -s])
    z_R = np.array([0.0, -1.0, 0.0])
    R_CR = np.column_stack([x_R, y_R, z_R])
    if np.linalg.det(R_CR) < 0:  # keep a right-handed frame
        R_CR = np.column_stack([y_R, x_R, z_R])
    return make_pose(R_CR, np.array([0.0, 0.0, distance_m]))


@dataclass
class View:
    """One calibration view: the posture, the truth and the estimate."""

    q: np.ndarray  # (6,) rad
    X_WC: np.ndarray  # 4x4 true camera pose
    K: np.ndarray  # (3, 3) estimated intrinsics
    R_CW: np.ndarray  # (3, 3) estimated
    p_WC: np.ndarray  # (3,) m, estimated camera position in W
    reprojection_px: float  # RMS over the marks

    def errors(self, camera: PinholeCamera) -> dict[str, float]:
        """Relative intrinsics errors, rotation error (deg), position error (mm), skew."""
        est = {"fx": self.K[0, 0], "fy": self.K[1, 1], "cx": self.K[0, 2], "cy": self.K[1, 2]}
        out = {f"{k}_rel": float((est[k] - getattr(camera, k)) / getattr(camera, k))
               for k in INTRINSICS}
        dR = self.R_CW @ self.X_WC[:3, :3]  # R_CW_est R_WC_true: identity if exact
        out["rotation_deg"] = float(np.rad2deg(np.linalg.norm(axis_angle_from_rotation(dR))))
        out["position_mm"] = float(1e3 * np.linalg.norm(self.p_WC - self.X_WC[:3, 3]))
        out["skew_px"] = float(self.K[0, 1])
        out["reprojection_px"] = self.reprojection_px
        return out


def _rig_world(s: Scenario, kin: PumaKinematics) -> np.ndarray:
    X_WCd = kin.X_WC(np.asarray(s.task.desired_q, float))
    X_WR = X_WCd @ rig_pose_in_camera(s.calibration.rig_distance_m)
    return transform_points(X_WR, rig_points())


def calibration_views(
    s: Scenario,
    kin: PumaKinematics,
    poses: int | None = None,
    noise_px: float | None = None,
    method: str | None = None,
    seed: int | None = None,
) -> list[View]:
    """Estimate M from each of `poses` seeded random views of the rig (defaults: scenario's).

    Raises ScenarioError if no posture near task.desired_q sees the whole rig.
    """
    cal = s.calibration
    poses = cal.poses if poses is None else int(poses)
    noise_px = cal.noise_px if noise_px is None else float(noise_px)
    method = cal.method if method is None else method
    seed = s.seed if seed is None else int(seed)
    camera = true_camera(s)
    p_WP = _rig_world(s, kin)
    rng = np.random.default_rng(seeds.calibration(seed))
    qd = np.asarray(s.task.desired_q, float)
    views = []
    for _ in range(MAX_DRAWS):
        if len(views) == poses:
            break
        q = qd + rng.uniform(-1.0, 1.0, 6) * POSE_SPREAD_RAD
        noise = rng.normal(0.0, 1.0, (len(p_WP), 2))
        if not kin.within_limits(q):
            continue
        X_WC = kin.X_WC(q)
        uv, Z = camera.project_world(X_WC, p_WP)
        if not np.all(camera.visible(uv, Z)):
            continue
        uv = uv + noise_px * noise
        M = estimate_projection_matrix(p_WP, uv, method=method)
        K, R_CW, p_CW = decompose_projection_matrix(M)
        rms = float(np.sqrt(np.mean(reprojection_error(M, p_WP, uv) ** 2)))
        views.append(View(q, X_WC, K, R_CW, -R_CW.T @ p_CW, rms))
    if len(views) < poses:
        raise ScenarioError(f"calibration: only {len(views)} of {poses} postures near "
                            "task.desired_q see the whole rig; move calibration.rig_distance_m")
    return views


def intrinsics_from_views(views: list[View], camera: PinholeCamera) -> PinholeCamera:
    """The median of the views' (fx, fy, cx, cy), with the true camera's image size."""
    K = np.median(np.stack([v.K for v in views]), axis=0)
    return PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], camera.width, camera.height)


def calibrated_camera(s: Scenario, kinematics: PumaKinematics | None = None) -> PinholeCamera:
    """The camera the controller believes under controller.intrinsics: calibrated.

    Deterministic from the scenario (its seed and `calibration` section).
    """
    kin = kinematics or PumaKinematics()
    return intrinsics_from_views(calibration_views(s, kin), true_camera(s))
