"""The RIVES epipolar visual servo (P. Rives, IROS 2000, as EGT's SIM_Rives00.m ships it).

Frames and conventions (Drake's camera: X right, Y down, Z forward). View a = the current
camera C, view d = the desired camera Cd. F in pixels satisfies uv_d^T F uv_a = 0; in
normalized coordinates Fn = K^T F K, x_d^T Fn x_a = 0, and for poses Fn ~ E = [t]x R with
(R, t) = X_CdC (p_Cd = R p_C + t). Twists are V_C = (v_C m/s, w_C rad/s) expressed in C.

The epipolar errors e_i = x~_i^T Fn x~_i and their rotational rows L (N, 3) are
controllers.epipolar_task's (with the frame's Fn: the loop's estimate or the law's own
calibrated pencil estimate).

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

import math

import numpy as np
from pydrake.common.containers import namedview

from controllers.base import (
    DIAG_INDEX,
    EPIPOLAR_VALID,
    Command,
    Fault,
    Observation,
    add_fault,
    empty_diagnostics,
    record_visibility,
)
from controllers.epipolar_task import (
    ROW_FORMS,
    normalized_fundamental,
    rotation_error,
    rotation_from_fundamental,
)
from controllers.gain_schedule import GainSchedule
from controllers.ibvs import IbvsLaw, least_squares
from models.kinematics import PumaKinematics
from vision.camera import PinholeCamera
from vision.errors import VisionError
from vision.interaction import interaction_matrix_unchecked
from vision.transforms import axis_angle_from_rotation

VARIANTS = ("vision", "egt")
_ZERO3 = np.zeros(3)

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
_PHASE, _PENCIL = MEMORY.index("phase"), MEMORY.index("pencil_frames")


class _FrameMemory:
    """The memory (MEMORY's names) as plain Python floats for one frame of the law: read from
    the memory vector, changed by name, written back with `vector()`. (A RivesMemory
    namedview would name the entries as well, but each of its ~15 reads and writes a frame
    costs ~0.5 us against ~30 ns here, on the per-frame path.)"""

    __slots__ = MEMORY

    def __init__(self, memory: np.ndarray) -> None:
        for name, value in zip(MEMORY, np.asarray(memory, dtype=float).tolist(), strict=True):
            setattr(self, name, value)

    def vector(self) -> np.ndarray:
        """A new memory vector (len(MEMORY),) of the current values."""
        return np.array([getattr(self, name) for name in MEMORY], dtype=float)
FINAL_BY_ERROR = 1.0
FINAL_BY_INVALID_F = 2.0
FINAL_BY_STALL = 3.0
STALL_FRAMES = 25  # phase 2 without a 1 % improvement for this many frames hands over to IBVS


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
    current depths Z (N,) m, applied to the pixel error (N, 2), for finite inputs with Z > 0
    (the ports check them). Once the orientation is aligned it is the first-order estimate
    of the camera's position error in C."""
    L_v = interaction_matrix_unchecked(uv, Z, camera.fx, camera.fy, camera.cx, camera.cy)
    return least_squares(np.ascontiguousarray(L_v[:, :3]), (uv - uv_desired).reshape(-1))


def egt_translation_gradient(camera_pose_error: np.ndarray) -> np.ndarray:
    """EGT's 2 (t - t*) expressed in C (3,) m, from the ground-truth pose error."""
    return 2.0 * np.asarray(camera_pose_error[:3], dtype=float)


class RivesLaw:
    """RIVES for the PUMA's eye-in-hand camera (implements controllers.base.ServoLaw).

    camera: intrinsics the controller believes; Z_desired (N,) m (for the phase-3 IBVS);
    gain (1/s); variant "vision" | "egt"; switch_threshold: ||L^+ e|| (rad) that ends phase 1;
    translation_gain: beta of phase 2; final_px: feature error (px) that latches phase 3;
    spurious_angle / recover_angle (rad): see the module docstring. gain_schedule: an adaptive
    GainSchedule replaces `gain` by lambda(||task||_inf) (phases 1-2: the rotational task in
    rad; phase 3: IBVS's normalized image error).
    The camera twist goes to joint rates through an IbvsLaw's `to_joint_rates` (DLS on the
    PUMA camera Jacobian plus joint/velocity limit shaping), exactly as IBVS does.
    """

    name = "rives"
    # The inverse maps the law applies (controllers.ann): J_C^-1, L^+ (phase 3) and L_v^+
    # (phase 2's translation); L_e^+ (phase 1) stays analytic (it does not generalize).
    inverse_maps = ("joint", "image", "trans")
    needs_fundamental = True  # the epipolar phases read F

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
        sigma_threshold: float = 0.02,
        max_damping: float = 0.05,
        rows: str = "exact",
        spurious_angle: float = np.pi / 2,
        recover_angle: float = 0.5,
        gain_schedule: GainSchedule | None = None,
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"RivesLaw: variant {variant!r}, expected one of {VARIANTS}")
        if rows not in ROW_FORMS:
            raise ValueError(f"RivesLaw: rows {rows!r}, expected one of {ROW_FORMS}")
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
        self.rows = rows
        self.spurious_angle = float(spurious_angle)
        self.recover_angle = float(recover_angle)
        # Phase 3 and the joint mapping are IBVS's own (composition, not a copy).
        self.ibvs = IbvsLaw(camera, kinematics, Z_desired, period_s, gain=gain,
                            sigma_threshold=sigma_threshold,
                            max_damping=max_damping, gain_schedule=gain_schedule)
        self.schedule = gain_schedule if gain_schedule is not None and gain_schedule.adaptive \
            else None

    @property
    def needs_pose_error(self) -> bool:
        """The egt variant reads the ground-truth camera pose error."""
        return self.variant == "egt"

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

    def _enter_final(self, mem: _FrameMemory, t: float, reason: float) -> None:
        mem.phase = 3.0
        mem.final_time_s = t
        mem.final_reason = reason

    def reads_fundamental(self, memory: np.ndarray) -> bool:
        """Whether the next frame, from `memory`, reads F: phases 1-2 do; phase 3 (IBVS,
        latched) only records it (pencil_frames, e_norm, phi1_norm, epipolar_valid), which
        `complete_deferred_epipolar` fills in after the run when the loop did not estimate
        F for those frames."""
        return float(memory[_PHASE]) < 2.5

    def camera_twist(
        self, obs: Observation, memory: np.ndarray, diag: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """One frame of the law for a free-flying camera: (V_C (6,) or None, new memory).

        Fills diag (feature error, n_visible, phase, epipolar_valid, faults). None means too
        few marks (TARGET_LOST). Never returns a non-finite twist. With
        obs.epipolar_deferred (phase 3 only) the frame's record of F is left out: e_norm and
        phi1_norm 0, pencil_frames unchanged, epipolar_valid 0 (complete_deferred_epipolar).
        """
        mem = _FrameMemory(memory)  # (a copy: the caller's memory is left as it is)
        k = int(mem.frame)
        mem.frame = k + 1
        m = np.asarray(obs.visible, dtype=bool)
        n_vis = int(np.count_nonzero(m))
        if obs.epipolar_deferred:
            if mem.phase < 2.5:
                raise ValueError(f"{self.name}: F deferred in phase {mem.phase:g}: only "
                                 "phase 3 does not read it (reads_fundamental)")
            mem.e_norm = mem.phi1_norm = 0.0
            if mem.recovering > 0.5:
                add_fault(diag, Fault.SPURIOUS_EQUILIBRIUM)
            diag[DIAG_INDEX["phase"]] = 3
            return self.final_twist(obs, diag), mem.vector()
        err = obs.feature_error_px()
        Fn, valid = self._epipolar_frame(mem, obs.F, obs.epipolar_valid, obs.uv,
                                         obs.uv_desired, m, diag)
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
            return self.final_twist(obs, diag), mem.vector()

        record_visibility(diag, obs, err)
        xy = self.camera.to_normalized_unchecked(uv)
        phi1 = self._record_epipolar(mem, Fn, xy)
        if phase == 1:
            V_C = self._phase1(obs, mem, diag, Fn, xy, phi1, k, uv_d)
            if V_C is not None:
                return V_C, mem.vector()
        diag[DIAG_INDEX["phase"]] = 2
        return rives_twist(phi1, self.translation_gradient(obs, uv, uv_d, Z, diag),
                           self._gain(phi1), self.translation_gain), mem.vector()

    def _gain(self, task: np.ndarray) -> float:
        """lambda (1/s) for the rotational task `task` (3,) rad of phases 1-2 (the adaptive
        schedule reads its infinity norm; phase 3 is IBVS's, on the image error)."""
        return self.gain if self.schedule is None else self.schedule(task)

    # -- the inverse maps: the learned law overrides these two (controllers.ann.law) -------

    def final_twist(self, obs: Observation, diag: np.ndarray) -> np.ndarray | None:
        """Phase 3: IBVS's camera twist (6,) (fills n_visible, feature error, faults)."""
        return self.ibvs.twist(obs, diag)

    def translation_gradient(self, obs: Observation, uv: np.ndarray, uv_d: np.ndarray,
                             Z: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """Phase 2's translation gradient (3,) m on the visible marks uv, uv_d (px), Z (m)."""
        if self.variant == "egt":
            return egt_translation_gradient(obs.camera_pose_error)
        return vision_translation_gradient(uv, uv_d, Z, self.camera)

    @staticmethod
    def _stalled(mem: _FrameMemory, err: float, k: int) -> bool:
        """Track phase 2's best error; True after STALL_FRAMES frames without 1 % progress."""
        if err < 0.99 * mem.best_error_px:
            mem.best_error_px = err
            mem.best_frame = k
        return k - mem.best_frame >= STALL_FRAMES

    def _epipolar_frame(self, mem: _FrameMemory, F: np.ndarray | None, epipolar_valid: bool,
                        uv: np.ndarray, uv_desired: np.ndarray, m: np.ndarray,
                        diag: np.ndarray) -> tuple[np.ndarray | None, bool]:
        """The frame's Fn (the loop's F, or the pencil fallback) and its record in mem
        (pencil_frames, e_norm = phi1_norm = 0) and diag (epipolar_valid, the
        EPIPOLAR_DEGENERATE fault): (Fn or None, valid)."""
        Fn, source = normalized_fundamental(F, epipolar_valid, uv, uv_desired, m, self.camera)
        valid = Fn is not None
        mem.pencil_frames += float(source == "pencil")
        mem.e_norm = mem.phi1_norm = 0.0
        diag[DIAG_INDEX["epipolar_valid"]] = float(valid)
        if not valid:
            add_fault(diag, Fault.EPIPOLAR_DEGENERATE)
        return Fn, valid

    def final_epipolar_valid(self, valid: bool, estimated_valid: bool) -> float:
        """Phase 3's diagnostics epipolar_valid: whether the frame's Fn was usable."""
        return float(valid)

    def complete_deferred_epipolar(self, uv: np.ndarray, visible: np.ndarray,
                                   uv_desired: np.ndarray, fundamental: np.ndarray,
                                   status: np.ndarray, memory: np.ndarray,
                                   diagnostics: np.ndarray) -> None:
        """Fill in, in place, the phase-3 record of F for the frames whose F was deferred
        (row k >= 1 with reads_fundamental(memory[k - 1]) False), exactly as an undeferred
        frame computes it (_epipolar_frame, _record_epipolar).

        Logs of K frames: uv (K, 2N) px, visible (K, N), uv_desired (N, 2) px, fundamental
        (K, 9) and status (K, 4) (controllers.base.EpipolarStatus: the loop's estimate of
        each frame), memory (K, len(MEMORY)) and diagnostics (K, len(DIAGNOSTICS)), changed
        in place.
        """
        n = uv_desired.shape[0]
        for k in range(1, len(memory)):
            if self.reads_fundamental(memory[k - 1]):
                continue
            uv_k, m = uv[k].reshape(n, 2), visible[k] > 0.5
            estimated_valid = bool(status[k, EPIPOLAR_VALID] > 0.5)
            mem = _FrameMemory(memory[k])
            mem.pencil_frames = float(memory[k - 1, _PENCIL])
            d = diagnostics[k]
            Fn, valid = self._epipolar_frame(mem, fundamental[k].reshape(3, 3),
                                             estimated_valid, uv_k, uv_desired, m, d)
            if valid:
                self._record_epipolar(mem, Fn, self.camera.to_normalized_unchecked(
                    uv_k if m.all() else uv_k[m]))
            d[DIAG_INDEX["epipolar_valid"]] = self.final_epipolar_valid(valid, estimated_valid)
            memory[k] = mem.vector()

    def _record_epipolar(self, mem: _FrameMemory, Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
        phi1, e, _ = rotation_error(Fn, xy, self.rows)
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
            return rotation_twist(theta_u, self._gain(theta_u))
        if mem.phi1_norm >= self.switch_threshold:
            return rotation_twist(phi1, self._gain(phi1))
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
            theta_u = axis_angle_from_rotation(R)
            return rotation_twist(theta_u, self._gain(theta_u))
        mem.phase = 2.0
        mem.switch_time_s = obs.t
        mem.switch_iteration = k
        mem.best_frame = k
        return None
