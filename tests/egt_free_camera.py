"""A free-flying camera (no robot) running RIVES: EGT's SIM_Rives00 demo loop, for the tests.

Used by tests/test_rives.py and tests/test_law_rives.py to check the law against EGT's own
demo poses without the arm; not production code.
"""

from __future__ import annotations

import copy

import numpy as np

from controllers.base import DIAG_INDEX, empty_diagnostics, frame_observation
from controllers.rives import RivesLaw, RivesMemory
from vision.transforms import (
    camera_pose_error,
    invert_pose,
    rotation_from_axis_angle,
    transform_points,
)


def egt_camera_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """X_WC (4x4) in Drake's camera convention for EGT's f_Rt2H(R, t).

    EGT puts the camera at world position t with orientation Rx(-pi/2) R. Rx(-pi/2) has
    columns (1, 0, 0), (0, 0, -1), (0, 1, 0): camera x = world +x (right), y = world -z
    (down), z = world +y (the optical axis, forward), i.e. already X right, Y down, Z forward,
    so R_WC = Rx(-pi/2) R and p_WC = t.
    """
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    X = np.eye(4)
    X[:3, :3] = Rx @ np.asarray(R, float)
    X[:3, 3] = np.asarray(t, float)
    return X


def free_camera_rollout(
    law: RivesLaw,
    X_WC0: np.ndarray,
    X_WCd: np.ndarray,
    p_WP: np.ndarray,
    steps: int,
) -> dict[str, np.ndarray]:
    """Run `law` on a free-flying camera for `steps` frames of law.period_s.

    Each frame: project p_WP (N, 3) m with law.camera (points in front count as visible; the
    image bounds are ignored), estimate F with the loop's estimator
    (vision.epipolar_estimate.estimate_epipolar), ask law.camera_twist, and integrate
    R_WC <- R_WC exp([w_C]x T) (exact), p_WC <- p_WC + R_WC v_C T (first order, as EGT).
    Returns per-frame arrays: X_WC (K, 4, 4), V_C (K, 6), pose_error (K, 6), phase (K,),
    feature_error_px (K,), faults (K,), phi1_norm (K,) (NaN-free; 0 when F is invalid),
    memory (K, m).
    """
    cam = law.camera
    uv_d, _ = cam.project(transform_points(invert_pose(X_WCd), p_WP))
    Z_d = transform_points(invert_pose(X_WCd), p_WP)[:, 2]
    law = copy.copy(law)  # the caller's law keeps its own desired depths
    law.ibvs = copy.copy(law.ibvs)
    law.ibvs.Z_desired = Z_d
    X = np.array(X_WC0, dtype=float)
    memory = law.initial_memory()
    out = {k: [] for k in ("X_WC", "V_C", "pose_error", "phase", "feature_error_px", "faults",
                           "phi1_norm", "memory")}
    T = law.period_s
    for k in range(steps):
        p_CP = transform_points(invert_pose(X), p_WP)
        uv, Z = cam.project(p_CP)
        vis = Z > 1e-6
        obs = frame_observation(uv, uv_d, Z, vis, np.zeros(6), t=k * T,
                                camera_pose_error=camera_pose_error(X, X_WCd))
        diag = empty_diagnostics()
        V_C, memory = law.camera_twist(obs, memory, diag)
        V_C = np.zeros(6) if V_C is None else V_C
        phi = RivesMemory(memory).phi1_norm
        for key, val in (("X_WC", X.copy()), ("V_C", V_C), ("pose_error", obs.camera_pose_error),
                         ("phase", diag[DIAG_INDEX["phase"]]),
                         ("feature_error_px", diag[DIAG_INDEX["feature_error_px"]]),
                         ("faults", diag[DIAG_INDEX["faults"]]), ("phi1_norm", phi),
                         ("memory", memory.copy())):
            out[key].append(val)
        R = X[:3, :3]
        X[:3, 3] = X[:3, 3] + R @ V_C[:3] * T
        X[:3, :3] = R @ rotation_from_axis_angle(V_C[3:] * T)
    return {k: np.array(v) for k, v in out.items()}
