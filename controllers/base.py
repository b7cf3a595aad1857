"""The contract every visual-servo law shares: what it observes, what it returns.

A *law* is plain Python (no Drake systems): it maps one camera frame's observation and a
small memory vector to a joint-rate command. `diagrams.servo_controller.VisualServoController`
wraps any law in a LeafSystem with the same ports, so scenarios swap laws by name, and the
kinematic fast path (`simulation.kinematic_loop`) calls the very same law objects.

Units: pixels (px), metres (m), radians (rad), seconds (s).

Every law imports the same few names of this contract (Observation, Command, Fault,
add_fault, empty_diagnostics, record_visibility, DIAG_INDEX), so controllers/ibvs.py, rives.py
and ann/law.py open with the same import list: that is the shared contract, not copied code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntFlag
from typing import Protocol

import numpy as np
from pydrake.common.containers import namedview

from common.jit import njit
from vision.epipolar_estimate import EPIPOLAR_STATUS, estimate_epipolar


class Fault(IntFlag):
    """Runtime conditions a law reports (bit flags; several may hold at once)."""

    NONE = 0
    FEW_VISIBLE = 1  # some marks out of view or behind the camera; running on the subset
    TARGET_LOST = 2  # too few marks left for this law
    SINGULAR = 4  # robot Jacobian ill-conditioned; damped least squares active
    JOINT_LIMIT = 8  # a joint rate was clamped near a joint limit
    EPIPOLAR_DEGENERATE = 16  # F undefined (zero baseline, coplanar marks); fallback active
    SPURIOUS_EQUILIBRIUM = 32  # epipolar error ~0 with a ~180 deg rotation about the baseline
    OUT_OF_DISTRIBUTION = 64  # learned law's input far outside its training range
    NONFINITE = 128  # the law produced a non-finite command (replaced by zero)
    POSE_UNAVAILABLE = 256  # a law's pose/rotation estimate failed this frame; zero command
    OUT_OF_DISTRIBUTION_STOP = 512  # learned law outside its box refuses to command (stop)


# Fixed layout of the diagnostics output (one float each).
DIAGNOSTICS: tuple[str, ...] = (
    "feature_error_px",  # RMS over visible marks of |uv - uv*| (px)
    "n_visible",  # marks used this frame
    "jacobian_condition",  # condition number of the 6x6 camera Jacobian J_C(q)
    "damping",  # damped-least-squares damping used (same units as J's singular values)
    "phase",  # law-specific phase (RIVES: 1 rotation, 2 translation, 3 final IBVS)
    "epipolar_valid",  # 1 if the F used this frame was valid
    "ood_score",  # learned law: max |z-score| of its normalized input (0 for analytic laws)
    "faults",  # Fault bit flags, as a float
)
# The laws write and the monitors read the diagnostics by these indices. A namedview would
# name them as well, but wrapping the array costs ~1 us per frame per law helper, and the
# per-frame path is speed-tested; the layout above is the one place the names live.
DIAG_INDEX = {name: i for i, name in enumerate(DIAGNOSTICS)}
# The epipolar status vector a law reads (vision.epipolar_estimate.EPIPOLAR_STATUS).
EpipolarStatus = namedview("EpipolarStatus", EPIPOLAR_STATUS)
EPIPOLAR_VALID = EPIPOLAR_STATUS.index("valid")  # the per-frame path reads it by index


@dataclass
class Observation:
    """One camera frame as a law sees it.

    uv, uv_desired: (N, 2) px, current and desired features (camera C, X right, Y down).
    Z: (N,) m, depth of each mark along C's z axis (the projector's; laws apply their
       depth policy and any modelled depth error).
    visible: (N,) bool, in view and in front of the camera.
    q, v: (6,) rad and rad/s, the arm's measured joint positions and rates.
    F: (3, 3) fundamental matrix in pixels with uv_desired^T F uv = 0, or None.
    epipolar_valid: whether F is usable.
    camera_pose_error: (6,) ground truth [p_CdC expressed in C (m), theta*u of R_CdC (rad)];
       only ground-truth variants (rives/egt) may read it.
    t: s, frame time.
    qdot_prev: (6,) rad/s, the command of the previous frame (Delta q_{k-1} = qdot_prev * T).
    epipolar_deferred: F was not estimated for this frame because the law said it does not
       read it (`reads_fundamental(law, memory)` False; F is then 0, not valid): the law
       leaves out what it only records of F, and the loop fills that in after the run
       (the law's `complete_deferred_epipolar`).
    """

    uv: np.ndarray
    uv_desired: np.ndarray
    Z: np.ndarray
    visible: np.ndarray
    q: np.ndarray
    v: np.ndarray = field(default_factory=lambda: np.zeros(6))
    F: np.ndarray | None = None
    epipolar_valid: bool = False
    camera_pose_error: np.ndarray = field(default_factory=lambda: np.zeros(6))
    t: float = 0.0
    qdot_prev: np.ndarray = field(default_factory=lambda: np.zeros(6))
    epipolar_deferred: bool = False

    @property
    def num_points(self) -> int:
        return int(self.uv.shape[0])

    def feature_error_px(self) -> float:
        """RMS over visible marks of the pixel distance to the desired features (inf when
        none is visible)."""
        return visible_error(self.uv, self.uv_desired, self.visible)[1]


def frame_observation(
    uv: np.ndarray,
    uv_desired: np.ndarray,
    Z: np.ndarray,
    visible: np.ndarray,
    q: np.ndarray,
    *,
    t: float = 0.0,
    qdot_prev: np.ndarray | None = None,
    camera_pose_error: np.ndarray | None = None,
) -> Observation:
    """An Observation of one frame, with F estimated from uv against uv_desired exactly as the
    diagram's EpipolarEstimator does (vision.epipolar_estimate.estimate_epipolar)."""
    F, _, _, status = estimate_epipolar(uv, uv_desired, visible)
    return Observation(
        uv=uv, uv_desired=uv_desired, Z=Z, visible=np.asarray(visible, dtype=bool),
        q=np.array(q, dtype=float), F=F, epipolar_valid=bool(status[EPIPOLAR_VALID] > 0.5),
        camera_pose_error=np.zeros(6) if camera_pose_error is None else camera_pose_error,
        t=t, qdot_prev=np.zeros(6) if qdot_prev is None else qdot_prev,
    )


@dataclass
class Command:
    """A law's output for one frame: joint rates (6,) rad/s, new memory, diagnostics."""

    qdot: np.ndarray
    memory: np.ndarray
    diagnostics: np.ndarray


def empty_diagnostics() -> np.ndarray:
    d = np.zeros(len(DIAGNOSTICS))
    return d


class ServoLaw(Protocol):
    """What VisualServoController and the kinematic loop need of a law.

    needs_fundamental: whether the law reads Observation.F / epipolar_valid. A law that
    declares False gets no F estimate (F None or 0, not valid): the Drake loop then has no
    EpipolarEstimator. A law that does not declare it is given F (`needs_fundamental`).
    A law that reads F may also say, frame by frame, whether the next command reads it
    (`reads_fundamental(memory) -> bool`, e.g. RIVES: not in its IBVS phase 3): the Drake loop
    then does not estimate F for that frame (Observation.epipolar_deferred), computes the F
    and status logs after the run from the logged frames, and has the law fill in its own
    records of F there (`complete_deferred_epipolar`).
    needs_pose_error: whether the law reads Observation.camera_pose_error (the ground truth);
    with False the Drake loop has no CameraPoseError (its log is computed from the logged
    states after the run). A law that does not declare it is given it (`needs_pose_error`).
    """

    name: str
    period_s: float
    needs_fundamental: bool

    def memory_size(self) -> int: ...

    def initial_memory(self) -> np.ndarray: ...

    def command(self, obs: Observation, memory: np.ndarray) -> Command: ...


def needs_fundamental(law: ServoLaw) -> bool:
    """Whether `law` reads the fundamental matrix (True unless it declares otherwise)."""
    return bool(getattr(law, "needs_fundamental", True))


def reads_fundamental(law: ServoLaw, memory: np.ndarray) -> bool:
    """Whether `law`'s next command, from `memory`, reads F (its `reads_fundamental(memory)`
    if it declares one, else `needs_fundamental(law)`)."""
    f = getattr(law, "reads_fundamental", None)
    return needs_fundamental(law) if f is None else bool(f(memory))


def needs_pose_error(law: ServoLaw) -> bool:
    """Whether `law` reads the ground-truth camera pose error (True unless it declares
    otherwise)."""
    return bool(getattr(law, "needs_pose_error", True))


def finite_or_zero(qdot: np.ndarray, diag: np.ndarray) -> np.ndarray:
    """Replace a non-finite command by zero and raise the NONFINITE flag in `diag`."""
    if np.isfinite(qdot).all():
        return qdot
    diag[DIAG_INDEX["faults"]] = float(int(diag[DIAG_INDEX["faults"]]) | Fault.NONFINITE)
    return np.zeros_like(qdot)


def record_visibility(diag: np.ndarray, obs: Observation, error_px: float | None = None) -> int:
    """Write n_visible and feature_error_px (error_px, or obs.feature_error_px()) into `diag`,
    flag FEW_VISIBLE when a mark is hidden; returns n_visible."""
    n_vis, rms = visible_error(obs.uv, obs.uv_desired, obs.visible)
    diag[DIAG_INDEX["n_visible"]] = n_vis
    diag[DIAG_INDEX["feature_error_px"]] = rms if error_px is None else error_px
    if n_vis < obs.num_points:
        add_fault(diag, Fault.FEW_VISIBLE)
    return n_vis


@njit
def visible_error(uv: np.ndarray, uv_desired: np.ndarray, visible: np.ndarray):
    """(n_visible, RMS px) over the visible marks of |uv_i - uv*_i|: sqrt(sum_visible
    |uv_i - uv*_i|^2 / n_visible), inf when none is visible; uv, uv_desired (N, 2) px,
    visible (N,) bool."""
    n_vis = 0
    acc = 0.0
    for i in range(uv.shape[0]):
        if visible[i]:
            n_vis += 1
            du, dv = uv[i, 0] - uv_desired[i, 0], uv[i, 1] - uv_desired[i, 1]
            acc += du * du + dv * dv
    if n_vis == 0:
        return 0, np.inf
    return n_vis, np.sqrt(acc / n_vis)


def add_fault(diag: np.ndarray, fault: Fault) -> None:
    """Set `fault` in the diagnostics vector's flags (in place)."""
    i = DIAG_INDEX["faults"]
    diag[i] = float(int(diag[i]) | int(fault))


def faults_of(diag: np.ndarray) -> Fault:
    return Fault(int(diag[DIAG_INDEX["faults"]]))
