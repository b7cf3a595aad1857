"""The RIVES epipolar visual servo (P. Rives, IROS 2000, as EGT's SIM_Rives00.m ships it).

Frames and conventions (Drake's camera: X right, Y down, Z forward). View a = the current
camera C, view d = the desired camera Cd. F in pixels satisfies uv_d^T F uv_a = 0; in
normalized coordinates Fn = K^T F K, x_d^T Fn x_a = 0, and for poses Fn ~ E = [t]x R with
(R, t) = X_CdC (p_Cd = R p_C + t). Twists are V_C = (v_C m/s, w_C rad/s) expressed in C.

Per visible mark i with normalized current point x~_i = (x_i, y_i, 1):

    e_i = x~_i^T Fn x~_i                     (zero for every mark when R_CdC = I)
    L_i = (Fn x~_i)[0:2] . L_w(x_i, y_i) + e_i (y_i, -x_i, 0)

with L_w the rotational block of the point interaction matrix (vision.interaction). The
first term is EGT's row (F treated as constant, only the left copy of x moves); the second
is the exact correction: under a pure camera rotation Fn x~ = [t]x (R p_C) / Z where R p_C
is constant, so only 1/Z changes, d(1/Z)/dt = (y w_x - x w_y) / Z. It vanishes with e, so
both forms share the equilibrium; tests/test_rives.py checks the exact one against finite
differences of e under a small rotation of C.

The law (chapter Eq. 37, W = [0_3 I_3]):

    phase 1  w_C = -gain L^+ e,  v_C = 0
    phase 2  V_C = -gain [W^+ (L^+ e) + beta (I - W^+ W) grad],  beta = translation_gain
             grad = [L_v^+ (s - s*); 0]  ("vision": the translational block L_v of the pixel
                                           interaction matrix at the current depths)
             grad = [2 p_CdC_C; 0]        ("egt": EGT's ground-truth gradient of
                                           ||t - t*||^2 -- NOT vision-only)
    phase 3  full IBVS (controllers.ibvs), latched, once the feature error < final_px in
             phase 2, or whenever F is invalid (zero baseline, < 8 marks, degenerate).

Phase 1 -> 2 is latched when ||L^+ e|| < switch_threshold, after a cheirality check: the
rotation R_CdC recovered from Fn (vision.epipolar.relative_pose_from_essential) must be
within `spurious_angle` of identity, else the rotational phase sits on the spurious
equilibrium (180 deg about the baseline, where x^T F x == 0 too): SPURIOUS_EQUILIBRIUM is
flagged and the law rotates by w_C = -gain theta*u(R_CdC from Fn) until the angle is below
`recover_angle`, then resumes phase 1. See docs/rives.md.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from pydrake.common.containers import namedview
from scipy.linalg import lapack

from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    frame_observation,
    record_visibility,
)
from controllers.ibvs import IbvsLaw, least_squares
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.epipolar import relative_pose_from_essential
from vision.errors import VisionError
from vision.interaction import interaction_matrix, interaction_matrix_unchecked
from vision.normalization import hartley_normalize_pair, similarity_matrix
from vision.transforms import axis_angle_from_rotation, homogeneous

VARIANTS = ("vision", "egt")
_GESVD = lapack.dgesvd
_ZERO3 = np.zeros(3)
MIN_EPIPOLAR_POINTS = 8

# Primary-task Jacobian of Eq. 37: phase 1 acts on the rotational half of the twist.
W_ROTATION = np.hstack([np.zeros((3, 3)), np.eye(3)])

# Memory layout (floats).
MEMORY = (
    "phase",  # 1 rotation, 2 translation, 3 final IBVS
    "switch_time_s",  # time of the 1 -> 2 switch (-1: not yet)
    "switch_iteration",  # frame index of the switch (-1)
    "final_time_s",  # time phase 3 was entered (-1)
    "frame",  # frames seen so far
    "recovering",  # 1 while rotating away from a detected spurious equilibrium
    "spurious_detections",  # how many phase-switch attempts found a spurious equilibrium
    "final_reason",  # why phase 3 was entered: 0 not yet, 1 feature error, 2 F invalid,
    # 3 phase 2 stalled
    "pencil_frames",  # frames whose F came from the law's own calibrated estimate
    "e_norm",  # ||e|| of the last frame (0 when F was unusable)
    "phi1_norm",  # ||L^+ e|| (rad) of the last frame (0 when F was unusable)
    "best_error_px",  # phase 2: lowest feature error so far (px)
    "best_frame",  # phase 2: frame of the last 1 % improvement
)
RivesMemory = namedview("RivesMemory", MEMORY)
MEM = {name: i for i, name in enumerate(MEMORY)}
FINAL_BY_ERROR = 1.0
FINAL_BY_INVALID_F = 2.0
FINAL_BY_STALL = 3.0
STALL_FRAMES = 25  # phase 2 without a 1 % improvement for this many frames hands over to IBVS


def epipolar_errors(Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """e_i = x~_i^T Fn x~_i (N,) for normalized current points xy (N, 2)."""
    xh = homogeneous(xy)
    return np.einsum("ni,ij,nj->n", xh, Fn, xh)


def rotational_rows(Fn: np.ndarray, xy: np.ndarray, form: str = "exact") -> np.ndarray:
    """de/dw_C (N, 3): rows L_i for a camera angular velocity w_C expressed in C (rad/s).

    form "egt": (Fn x~_i)[0:2] . L_w(x_i, y_i) (the toolbox's row, F held constant);
    form "exact": plus e_i (y_i, -x_i, 0), the true derivative of e under a camera rotation.
    """
    xh = homogeneous(xy)
    x, y = xy[:, 0], xy[:, 1]
    lines = xh @ Fn.T  # l_i = Fn x~_i, (N, 3)
    Lw_u = np.stack([x * y, -(1.0 + x * x), y], axis=-1)
    Lw_v = np.stack([1.0 + y * y, -x * y, -x], axis=-1)
    L = lines[:, :1] * Lw_u + lines[:, 1:2] * Lw_v
    if form == "egt":
        return L
    if form != "exact":
        raise ValueError(f"rotational_rows: form {form!r}, expected 'exact' or 'egt'")
    e = np.einsum("ni,ni->n", xh, lines)
    return L + e[:, None] * np.stack([y, -x, np.zeros_like(x)], axis=-1)


def rotation_error(Fn: np.ndarray, xy: np.ndarray, form: str = "exact"):
    """The rotational task error phi1 = L^+ e (3,) rad, with e (N,) and L (N, 3)."""
    if form not in ("exact", "egt"):
        raise ValueError(f"rotational_rows: form {form!r}, expected 'exact' or 'egt'")
    return rotation_error_unchecked(np.asarray(Fn, float), np.asarray(xy, float), form)


def rotation_error_unchecked(Fn: np.ndarray, xy: np.ndarray, form: str):
    """rotation_error for a finite Fn (3, 3) and points xy (N, 2) (the per-frame path):
    e and L from one product l_i = Fn x~_i, phi1 by QR least squares."""
    n = xy.shape[0]
    xh = np.ones((n, 3))
    xh[:, :2] = xy
    lines = np.dot(xh, Fn.T)
    e = (xh * lines).sum(axis=1)
    x, y = xy[:, 0], xy[:, 1]
    xy_ = x * y
    L = np.empty((n, 3))
    lu, lv = lines[:, 0], lines[:, 1]
    L[:, 0] = lu * xy_ + lv * (1.0 + y * y)
    L[:, 1] = lu * -(1.0 + x * x) + lv * -xy_
    L[:, 2] = lu * y + lv * -x
    if form == "exact":
        L[:, 0] += e * y
        L[:, 1] -= e * x
    return least_squares(L, e), e, L


def rotation_twist(phi1: np.ndarray, gain: float) -> np.ndarray:
    """Phase 1: V_C = (0, -gain L^+ e) (6,) (Eq. 37 with W = [0 I], whose W^+ = W^T)."""
    return np.concatenate((_ZERO3, -gain * np.asarray(phi1, float)))


def rives_twist(phi1: np.ndarray, grad_v: np.ndarray, gain: float, beta: float) -> np.ndarray:
    """Eq. 37: V_C = -gain [W^+ phi1 + beta (I - W^+ W) [grad_v; 0]] (6,).

    With W = [0 I]: W^+ = W^T and I - W^+ W = diag(1, 1, 1, 0, 0, 0), so
    V_C = -gain [beta grad_v; phi1].
    """
    return -gain * np.concatenate((beta * np.asarray(grad_v, float), np.asarray(phi1, float)))


def vision_translation_gradient(
    uv: np.ndarray, uv_desired: np.ndarray, Z: np.ndarray, camera: PinholeCamera
) -> np.ndarray:
    """L_v^+ (s - s*) (3,) m: the translational block of the pixel interaction matrix at the
    current depths Z (N,) m, applied to the pixel error (N, 2). Once the orientation is
    aligned it is the first-order estimate of the camera's position error in C."""
    L_v = interaction_matrix(uv, Z, camera)[:, :3]
    return least_squares(L_v, (uv - uv_desired).reshape(-1))


def vision_translation_gradient_unchecked(
    uv: np.ndarray, uv_desired: np.ndarray, Z: np.ndarray, camera: PinholeCamera
) -> np.ndarray:
    """vision_translation_gradient for finite inputs with Z > 0 (the per-frame path)."""
    L_v = interaction_matrix_unchecked(uv, Z, camera.fx, camera.fy, camera.cx, camera.cy)
    return least_squares(np.ascontiguousarray(L_v[:, :3]), (uv - uv_desired).reshape(-1))


def egt_translation_gradient(camera_pose_error: np.ndarray) -> np.ndarray:
    """EGT's 2 (t - t*) expressed in C (3,) m, from the ground-truth pose error."""
    return 2.0 * np.asarray(camera_pose_error[:3], dtype=float)


def rotation_from_fundamental(
    Fn: np.ndarray, xy: np.ndarray, xy_desired: np.ndarray
) -> tuple[np.ndarray, int]:
    """R_CdC (3, 3) recovered from Fn (treated as an essential matrix) by cheirality, and the
    number of marks triangulated in front of both cameras. Raises VisionError if degenerate."""
    R, _, n_front = relative_pose_from_essential(Fn, xy, xy_desired)
    return R, n_front


def _svd_full(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full SVD of a finite A by LAPACK gesvd (numpy's if it fails to converge)."""
    U, s, Vt, info = _GESVD(A, compute_uv=1, full_matrices=1)
    return (U, s, Vt) if info == 0 else np.linalg.svd(A, full_matrices=True)


def essential_deviation(E: np.ndarray) -> float:
    """How far E (3, 3) is from an essential matrix: (s1 - s2 + s3) / s1 (0 for one)."""
    s = np.linalg.svd(E, compute_uv=False)
    return float((s[0] - s[1] + s[2]) / s[0]) if s[0] > 0 else 1.0


def estimate_essential_pencil(
    xy: np.ndarray,
    xy_desired: np.ndarray,
    rank_tol: float = 1e-6,
    degeneracy_tol: float = 0.5,
    essential_tol: float = 0.1,
) -> np.ndarray | None:
    """Calibrated estimate of E, x_d^T E x_a = 0, from normalized points (N, 2), N >= 7.

    Unlike the linear 8-point it also works when the design matrix has rank 7, as for the
    8 corners of the case study's box: they lie on the quadrics x^2 = a^2, y^2 = b^2,
    z^2 = c^2 (target frame), so their 8 epipolar rows span only 7 dimensions and F is one
    member of a pencil F1 + a F2 (the 7-point situation). The members of rank 2 are the real
    roots of det(F1 + a F2) = 0; the true one is the (calibrated) essential one, so the root
    with the smallest essential_deviation is returned, projected onto singular values
    (1, 1, 0). Returns None when the null space is 3-D or more (zero baseline, planar marks:
    max(s8, rank_tol s1) / s7 > degeneracy_tol on Hartley-normalized rows, or all marks
    at one point in an image) or no member is essential within essential_tol.
    """
    if len(xy) < 7:
        return None
    # Both images Hartley-normalized (vision.normalization), homogeneous: H = [x1n 1 x2n 1].
    H, (ax, ay, bx, by), sa, sb, ok = hartley_normalize_pair(
        np.asarray(xy, float), np.asarray(xy_desired, float))
    if not ok:
        return None
    A = (H[:, 3:, None] * H[:, None, :3]).reshape(len(H), 9)  # rows for vec(F), row-major
    _, s, Vt = _svd_full(A)
    sv = np.zeros(9)
    sv[: s.size] = s
    if sv[6] <= 0 or max(sv[7], rank_tol * sv[0]) / sv[6] > degeneracy_tol:
        return None
    T1 = similarity_matrix(np.array([ax, ay]), sa)
    T2 = similarity_matrix(np.array([bx, by]), sb)
    G1, G2 = (T2.T @ Vt[i].reshape(3, 3) @ T1 for i in (-1, -2))
    a = np.array([-1.0, 0.0, 1.0, 2.0])
    coeffs = np.polyfit(a, [np.linalg.det(G1 + ai * G2) for ai in a], 3)
    roots = np.roots(coeffs)  # empty for an all-zero cubic
    candidates = [G2] + [G1 + r.real * G2 for r in roots if abs(r.imag) <= 1e-9 * (1 + abs(r))]
    scores = [essential_deviation(C) for C in candidates]
    best = candidates[int(np.argmin(scores))]
    if min(scores) > essential_tol:
        return None
    U, _, Vt_e = np.linalg.svd(best)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt_e


def normalized_fundamental(
    F: np.ndarray | None,
    epipolar_valid: bool,
    uv: np.ndarray,
    uv_desired: np.ndarray,
    visible: np.ndarray,
    camera: PinholeCamera,
) -> tuple[np.ndarray | None, str]:
    """The normalized Fn (x_d^T Fn x_a = 0, ||Fn||_F = 1) the law uses this frame, and where
    it came from (the law is invariant to the scale and sign of Fn; the unit norm only makes
    ||e|| comparable between frames).

    "estimator": the loop's 8-point F (pixels) when it is valid and >= 8 marks are visible,
    Fn = K^T F K. "pencil": otherwise estimate_essential_pencil on the visible marks (see
    there; needed for the box's 8 corners). "": neither is usable (Fn is None).
    """
    m = np.asarray(visible, dtype=bool)
    n_vis = int(m.sum())
    if n_vis < MIN_EPIPOLAR_POINTS:
        return None, ""
    if epipolar_valid and F is not None:
        F = np.asarray(F, float)
        if np.isfinite(F).all() and (F != 0.0).any():
            K = camera.K
            Fn = np.dot(np.dot(K.T, F), K)  # fundamental_to_normalized, F and K known good
            f = Fn.reshape(9)
            return Fn / math.sqrt(float(np.dot(f, f))), "estimator"
    if n_vis < m.shape[0]:
        uv, uv_desired = uv[m], uv_desired[m]
    E = estimate_essential_pencil(camera.to_normalized_unchecked(uv),
                                  camera.to_normalized_unchecked(uv_desired))
    return (E / np.linalg.norm(E), "pencil") if E is not None else (None, "")


class RivesLaw:
    """RIVES for the PUMA's eye-in-hand camera (implements controllers.base.ServoLaw).

    camera: intrinsics the controller believes; Z_desired (N,) m (for the phase-3 IBVS);
    gain (1/s); variant "vision" | "egt"; switch_threshold: ||L^+ e|| (rad) that ends phase 1;
    translation_gain: beta of phase 2; final_px: feature error (px) that latches phase 3;
    spurious_angle / recover_angle (rad): see the module docstring.
    The camera twist goes to joint rates through an IbvsLaw's `to_joint_rates` (DLS on the
    PUMA camera Jacobian plus joint/velocity limit shaping), exactly as IBVS does.
    """

    name = "rives"

    def __init__(
        self,
        camera: PinholeCamera,
        kinematics: PumaKinematics | None,
        Z_desired: np.ndarray,
        period_s: float,
        gain: float = 4.0,
        variant: str = "vision",
        switch_threshold: float = 1e-2,
        translation_gain: float = 1.5,
        final_px: float = 3.0,
        depth_scale: float = 1.0,
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
        rows: str = "exact",
        spurious_angle: float = np.pi / 2,
        recover_angle: float = 0.5,
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"RivesLaw: variant {variant!r}, expected one of {VARIANTS}")
        for key, val in (("gain", gain), ("switch_threshold", switch_threshold),
                         ("period_s", period_s)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"RivesLaw: {key} must be > 0, got {val}")
        if not (np.isfinite(translation_gain) and translation_gain >= 0):
            raise ValueError(f"RivesLaw: translation_gain must be >= 0, got {translation_gain}")
        if not (np.isfinite(final_px) and final_px >= 0):
            raise ValueError(f"RivesLaw: final_px must be >= 0, got {final_px}")
        self.camera = camera
        self.period_s = float(period_s)
        self.gain = float(gain)
        self.variant = variant
        self.switch_threshold = float(switch_threshold)
        self.translation_gain = float(translation_gain)
        self.final_px = float(final_px)
        self.depth_scale = float(depth_scale)
        self.rows = rows
        self.spurious_angle = float(spurious_angle)
        self.recover_angle = float(recover_angle)
        # Phase 3 and the joint mapping are IBVS's own (composition, not a copy).
        self.ibvs = IbvsLaw(camera, kinematics, Z_desired, period_s, gain=gain,
                            depth_scale=depth_scale, sigma_threshold=sigma_threshold,
                            max_damping=max_damping)

    def memory_size(self) -> int:
        return len(MEMORY)

    def initial_memory(self) -> np.ndarray:
        m = RivesMemory.Zero()
        m.phase = 1.0
        m.switch_time_s = m.switch_iteration = m.final_time_s = -1.0
        m.best_error_px = np.finfo(float).max
        return np.asarray(m)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        diag = empty_diagnostics()
        V_C, memory = self.camera_twist(obs, memory, diag)
        qdot = self.ibvs.to_joint_rates(obs, V_C, diag)
        return Command(qdot=qdot, memory=memory, diagnostics=diag)

    # -- the free-camera law -------------------------------------------------------------

    def _enter_final(self, mem: RivesMemory, t: float, reason: float) -> None:
        mem.phase = 3.0
        mem.final_time_s = t
        mem.final_reason = reason

    def camera_twist(
        self, obs: Observation, memory: np.ndarray, diag: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """One frame of the law for a free-flying camera: (V_C (6,) or None, new memory).

        Fills diag (feature error, n_visible, phase, epipolar_valid, faults). None means too
        few marks (TARGET_LOST). Never returns a non-finite twist.
        """
        mem = RivesMemory(np.array(memory, dtype=float, copy=True))
        k = int(mem.frame)
        mem.frame = k + 1
        m = np.asarray(obs.visible, dtype=bool)
        n_vis = int(np.count_nonzero(m))
        err = obs.feature_error_px()
        Fn, source = normalized_fundamental(obs.F, obs.epipolar_valid, obs.uv, obs.uv_desired,
                                            m, self.camera)
        valid = Fn is not None
        mem.pencil_frames += float(source == "pencil")
        mem.e_norm = mem.phi1_norm = 0.0
        diag[DIAG_INDEX["epipolar_valid"]] = float(valid)
        if not valid:
            add_fault(diag, Fault.EPIPOLAR_DEGENERATE)
        if mem.recovering > 0.5:
            add_fault(diag, Fault.SPURIOUS_EQUILIBRIUM)
        phase = int(round(mem.phase))
        if phase < 3 and not valid:
            self._enter_final(mem, obs.t, FINAL_BY_INVALID_F)
        elif phase == 2 and err < self.final_px:
            self._enter_final(mem, obs.t, FINAL_BY_ERROR)
        elif phase == 2 and self._stalled(mem, err, k):
            # Under pixel noise phase 2 can settle a few px above final_px (its translation
            # estimate is then as noisy as the error it regulates): IBVS finishes instead.
            self._enter_final(mem, obs.t, FINAL_BY_STALL)
        phase = int(round(mem.phase))
        diag[DIAG_INDEX["phase"]] = phase
        uv, uv_d, Z = obs.uv, obs.uv_desired, obs.Z
        if n_vis < obs.num_points:
            uv, uv_d, Z = uv[m], uv_d[m], Z[m]
        if phase == 3:
            if valid:
                self._record_epipolar(mem, Fn, self.camera.to_normalized_unchecked(uv))
            return self.final_twist(obs, diag), mem[:]

        record_visibility(diag, obs, err)
        xy = self.camera.to_normalized_unchecked(uv)
        phi1 = self._record_epipolar(mem, Fn, xy)
        if phase == 1:
            V_C = self._phase1(obs, mem, diag, Fn, xy, phi1, k, uv_d)
            if V_C is not None:
                return V_C, mem[:]
        diag[DIAG_INDEX["phase"]] = 2
        return rives_twist(self.rotation_task(obs, Fn, xy, phi1, diag),
                           self.translation_gradient(obs, uv, uv_d, Z, diag),
                           self.gain, self.translation_gain), mem[:]

    # -- the inverse maps: a learned law overrides these three (controllers.ann.factored) --

    def final_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """Phase 3: IBVS's camera twist (6,) (fills n_visible, feature error, faults)."""
        return self.ibvs.twist(obs, diag)

    def rotation_task(self, obs: Observation, Fn: np.ndarray, xy: np.ndarray,
                      phi1: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """The rotational task L_e^+ e (3,) rad in the phase-1/2 twist: the analytic phi1 of
        the visible marks xy (normalized), which the switch test also uses."""
        return phi1

    def translation_gradient(self, obs: Observation, uv: np.ndarray, uv_d: np.ndarray,
                             Z: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """Phase 2's translation gradient (3,) m on the visible marks uv, uv_d (px), Z (m)."""
        if self.variant == "egt":
            return egt_translation_gradient(obs.camera_pose_error)
        return vision_translation_gradient_unchecked(uv, uv_d, self.depth_scale * Z,
                                                     self.camera)

    @staticmethod
    def _stalled(mem: RivesMemory, err: float, k: int) -> bool:
        """Track phase 2's best error; True after STALL_FRAMES frames without 1 % progress."""
        if err < 0.99 * mem.best_error_px:
            mem.best_error_px = err
            mem.best_frame = k
        return k - mem.best_frame >= STALL_FRAMES

    def _record_epipolar(self, mem: RivesMemory, Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
        phi1, e, _ = rotation_error_unchecked(Fn, xy, self.rows)
        mem.e_norm = math.sqrt(float(np.dot(e, e)))
        mem.phi1_norm = math.sqrt(float(np.dot(phi1, phi1)))
        return phi1

    def _phase1(self, obs, mem, diag, Fn, xy, phi1, k, uv_d) -> np.ndarray | None:
        """Rotation phase; returns None once it has latched phase 2 this frame."""
        xy_d = self.camera.to_normalized_unchecked(uv_d)
        if mem.recovering > 0.5:
            try:
                R, _ = rotation_from_fundamental(Fn, xy, xy_d)
            except VisionError:
                self._enter_final(mem, obs.t, FINAL_BY_INVALID_F)
                diag[DIAG_INDEX["phase"]] = 3
                return self.final_twist(obs, diag)
            theta_u = axis_angle_from_rotation(R)
            if np.linalg.norm(theta_u) < self.recover_angle:
                mem.recovering = 0.0
            return rotation_twist(theta_u, self.gain)
        if mem.phi1_norm >= self.switch_threshold:
            return rotation_twist(self.rotation_task(obs, Fn, xy, phi1, diag), self.gain)
        # Candidate switch: is this the true alignment or the 180-degree twin?
        try:
            R, _ = rotation_from_fundamental(Fn, xy, xy_d)
            angle = float(np.linalg.norm(axis_angle_from_rotation(R)))
        except VisionError:
            angle = 0.0  # cannot tell; the switch proceeds (F was valid, so rarely reached)
        if angle > self.spurious_angle:
            mem.recovering = 1.0
            mem.spurious_detections += 1.0
            add_fault(diag, Fault.SPURIOUS_EQUILIBRIUM)
            return rotation_twist(axis_angle_from_rotation(R), self.gain)
        mem.phase = 2.0
        mem.switch_time_s = obs.t
        mem.switch_iteration = k
        mem.best_frame = k
        return None


# -- a free-flying camera (no robot): EGT's demo loop --------------------------------------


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
    from vision.transforms import (
        camera_pose_error,
        invert_pose,
        rotation_from_axis_angle,
        transform_points,
    )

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
