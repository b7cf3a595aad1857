"""The kinematic fast path: the same laws and kinematics as the Drake loop, without dynamics.

Each camera frame: observe the marks from X_WC(q) and estimate F (simulation.task.observe,
the same functions the diagram's systems call), ask the law (any ServoLaw) for qdot, and
integrate q <- q + qdot T, as if the arm tracked its joint-rate command perfectly. It is
used for training patterns, the network-vs-teacher comparison and quick sweeps. The sensing
path is the Drake loop's (simulation.task.sense: pixel noise, latency, dropout, the depth
source and its fault; the controller's intrinsics); what needs the plant or the rendered
image (torque limits, camera.model: rendered and its image faults) is refused with
KinematicPathError.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import DIAG_INDEX, Fault, ServoLaw, faults_of
from models.kinematics import PumaKinematics
from simulation.scenario import FaultParams
from simulation.task import ServoTask, observe, start_sensing


class KinematicPathError(ValueError):
    """The task has a fault or a camera the kinematic path cannot model."""


# What the kinematic path models: the whole sensing path the Drake loop's camera and
# DepthSource run (simulation.task.sense), so every fault acting there.
MODELLED_FAULTS = ("faults.pixel_noise_px", "faults.latency_frames", "faults.dropout",
                   "faults.intrinsics_error", "faults.depth_error")


def unmodelled(faults: FaultParams, camera_model: str) -> list[str]:
    """What the kinematic path cannot model in these faults and camera, each as
    'key=value (why)'; empty when it models them all (MODELLED_FAULTS, any sensing.depth
    but measured, which needs the rendered camera)."""
    bad = []
    if faults.torque_limit_scale != 1.0:
        bad.append(f"faults.torque_limit_scale={faults.torque_limit_scale:g} (no dynamics, "
                   "no torques)")
    if camera_model != "projected":
        bad.append(f"camera.model={camera_model} (no rendered image)")
    for key in ("image_noise_std", "image_blur_px", "image_lighting_change"):
        if getattr(faults, key):
            bad.append(f"faults.{key}={getattr(faults, key):g} (no rendered image)")
    return bad


def check_kinematic(task: ServoTask) -> None:
    """Refuse what the kinematic path cannot model, naming the key (KinematicPathError)."""
    bad = unmodelled(task.faults, task.camera_model)
    if bad:
        raise KinematicPathError("the kinematic path cannot model " + ", ".join(bad)
                                 + "; use the Drake loop")


@dataclass
class Rollout:
    """Per-frame arrays of one kinematic run (K frames)."""

    t: np.ndarray  # (K,) s
    q: np.ndarray  # (K, 6) rad, posture when frame k was taken
    uv: np.ndarray  # (K, N, 2) px
    Z: np.ndarray  # (K, N) m
    visible: np.ndarray  # (K, N) bool
    qdot: np.ndarray  # (K, 6) rad/s, the law's command at frame k
    diagnostics: np.ndarray  # (K, D)
    pose_error: np.ndarray  # (K, 6), ground truth
    status: str  # converged | not_converged | target_lost | nonfinite | out_of_distribution
    message: str

    @property
    def dq(self) -> np.ndarray:
        """Joint change per frame (K, 6) rad."""
        return self.qdot * (self.t[1] - self.t[0] if len(self.t) > 1 else 0.0)

    def feature_error_px(self) -> np.ndarray:
        return self.diagnostics[:, DIAG_INDEX["feature_error_px"]]


def rollout(
    task: ServoTask,
    law: ServoLaw,
    kinematics: PumaKinematics,
    steps: int | None = None,
    stop_when_converged: bool = False,
    q0: np.ndarray | None = None,
    on_frame=None,
    epipolar: bool = True,
) -> Rollout:
    """Run `law` on `task` for `steps` frames (default: task.duration_s worth).

    on_frame(k, obs, command), if given, is called every frame (state recording).
    epipolar=False skips the F estimate (F None, not valid), for laws that never read it.
    """
    check_kinematic(task)
    T = task.period_s
    K = steps if steps is not None else int(round(task.duration_s / T))
    q = np.array(task.q0 if q0 is None else q0, dtype=float)
    sensing = start_sensing(task, kinematics, q)
    memory = law.initial_memory()
    qdot_prev = np.zeros(6)
    rec = {k: [] for k in ("t", "q", "uv", "Z", "visible", "qdot", "diagnostics", "pose_error")}
    status, message = "not_converged", f"did not reach {task.converge_px} px in {K} frames"
    for k in range(K):
        t = k * T
        obs = observe(task, kinematics, q, k, qdot_prev, epipolar=epipolar, sensing=sensing)
        cmd = law.command(obs, memory)
        if on_frame is not None:
            on_frame(k, obs, cmd)
        for key, val in (("t", t), ("q", q.copy()), ("uv", obs.uv), ("Z", obs.Z),
                         ("visible", obs.visible),
                         ("qdot", cmd.qdot), ("diagnostics", cmd.diagnostics),
                         ("pose_error", obs.camera_pose_error)):
            rec[key].append(val)
        faults = faults_of(cmd.diagnostics)
        if faults & Fault.OUT_OF_DISTRIBUTION_STOP:
            status, message = "out_of_distribution", f"network input outside its training " \
                f"box at t = {t:.3f} s"
            break
        if faults & Fault.TARGET_LOST:
            status, message = "target_lost", f"target lost at t = {t:.3f} s"
            break
        if faults & Fault.NONFINITE:
            status, message = "nonfinite", f"non-finite command at t = {t:.3f} s"
            break
        if stop_when_converged and obs.feature_error_px() < task.converge_px:
            status, message = "converged", f"converged at t = {t:.3f} s"
            break
        memory = cmd.memory
        qdot_prev = cmd.qdot
        q = q + cmd.qdot * T
    arrays = {k: np.array(v) for k, v in rec.items()}
    if status == "not_converged" and len(arrays["t"]):
        if arrays["diagnostics"][-1, DIAG_INDEX["feature_error_px"]] < task.converge_px:
            status, message = "converged", "converged"
    return Rollout(status=status, message=message, **arrays)
