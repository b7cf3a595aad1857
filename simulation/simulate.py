"""Simulate one servo task in the Drake diagram, watch for runtime trouble, summarize it.

Runtime trouble ends the run with a named status and the time it happened, and the logs up
to that moment are kept: target lost, divergence, non-finite state, an exception in a
system, or Ctrl-C.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus
from tqdm import tqdm

from common.signals import stop_status
from controllers.base import DIAG_INDEX, Fault, ServoLaw, faults_of
from models.kinematics import PumaKinematics
from models.puma560 import EFFORT_LIMITS, JOINT_LIMITS_RAD, VELOCITY_LIMITS
from simulation.metrics import (
    camera_positions,
    detected_depth_error,
    event_times,
    feature_error_px,
    first_below,
    first_fault_times,
    growing_run,
    path_length,
    received_depth_error,
    time_to_converge,
    tracking_lag_px,
)
from simulation.servo import ServoDiagram, build_servo_diagram
from simulation.task import ServoTask
from vision.epipolar_estimate import EPIPOLAR_STATUS, estimate_epipolar_unchecked

# Statuses a run can end with.
CONVERGED = "converged"
NOT_CONVERGED = "not_converged"  # ran to the end without reaching the threshold (timeout)
TRACKING = "tracking"  # a moving target, followed to the end with a bounded lag (no fault)
TRACKING_WINDOW = 0.5  # the lag of a moving target is measured over the run's last half
TARGET_LOST = "target_lost"
DIVERGED = "diverged"
DIVERGENCE_RATIO = 2.0  # a growing error must exceed this multiple of the first one
CHUNK_S = 0.1  # progress-bar granularity (s of simulated time)
NONFINITE = "nonfinite"
OUT_OF_DISTRIBUTION = "out_of_distribution"  # a learned law with on_out_of_distribution: stop
INTERRUPTED = "interrupted"  # SIGINT; "terminated" for SIGTERM (common.signals)
ERROR = "error"


@dataclass
class RunResult:
    status: str
    message: str
    end_time_s: float
    logs: dict[str, np.ndarray]
    metrics: dict
    wall_time_s: float
    servo: ServoDiagram | None = field(default=None, repr=False)


class _Watch:
    """The run monitor, called at each camera frame time k T (simulate_task advances the
    simulator frame by frame, so no Python runs per plant step)."""

    def __init__(self, servo: ServoDiagram, task: ServoTask, stop_after_converged_s):
        self.servo = servo
        self.task = task
        self.stop_after = stop_after_converged_s
        self.last_frame = -1
        self.errors: list[float] = []
        self.below_since: float | None = None
        self.status = None
        self.message = ""

    def __call__(self, root_context) -> EventStatus:
        t = root_context.get_time()
        k = int(np.floor(t / self.task.period_s + 1e-9))
        if k == self.last_frame:
            return EventStatus.Succeeded()
        self.last_frame = k
        ctl = self.servo.controller
        diag = ctl.diagnostics_port.Eval(ctl.GetMyContextFromRoot(root_context))
        faults = faults_of(diag)
        x = self.servo.plant.GetPositionsAndVelocities(
            self.servo.plant.GetMyContextFromRoot(root_context), self.servo.model
        )
        if not np.all(np.isfinite(x)):
            return self._stop(ctl, NONFINITE, f"non-finite arm state at t = {t:.3f} s")
        if faults & Fault.NONFINITE:
            return self._stop(ctl, NONFINITE, f"non-finite command at t = {t:.3f} s")
        if faults & Fault.OUT_OF_DISTRIBUTION_STOP:
            return self._stop(ctl, OUT_OF_DISTRIBUTION,
                              f"network input outside its training box at t = {t:.3f} s "
                              f"(ood_score {float(diag[DIAG_INDEX['ood_score']]):.3g}; "
                              f"controller.ann.on_out_of_distribution: stop)")
        if faults & Fault.TARGET_LOST:
            n = int(diag[DIAG_INDEX["n_visible"]])
            return self._stop(ctl, TARGET_LOST, f"target lost at t = {t:.3f} s ({n} marks visible)")
        if t < 2 * self.task.period_s:
            return EventStatus.Succeeded()  # the first command has not been computed yet
        err = float(diag[DIAG_INDEX["feature_error_px"]])
        self.errors.append(err)
        # Diverged: the error grew for K frames in a row and is now DIVERGENCE_RATIO times
        # the start's (a tracking lag that settles, or RIVES's rotation-first phase, whose
        # pixel error transiently grows ~1.5x, is not divergence).
        if (growing_run(np.asarray(self.errors)) >= self.task.divergence_frames
                and err > max(10 * self.task.converge_px, DIVERGENCE_RATIO * self.errors[0])):
            return self._stop(ctl, DIVERGED,
                              f"feature error grew for {self.task.divergence_frames} frames, "
                              f"{err:.1f} px at t = {t:.3f} s")
        if self.stop_after is not None:
            if err < self.task.converge_px:
                self.below_since = t if self.below_since is None else self.below_since
                if t - self.below_since >= self.stop_after:
                    return self._stop(ctl, CONVERGED, f"converged, held {self.stop_after} s")
            else:
                self.below_since = None
        return EventStatus.Succeeded()

    def _stop(self, system, status: str, message: str) -> EventStatus:
        self.status, self.message = status, message
        return EventStatus.ReachedTermination(system, message)


def simulate_task(
    task: ServoTask,
    law: ServoLaw,
    meshcat: Meshcat | None = None,
    stop_after_converged_s: float | None = None,
    progress: bool = False,
    kinematics: PumaKinematics | None = None,
    desc: str | None = None,
    epipolar: bool | None = None,
) -> RunResult:
    """Build the diagram, simulate task.duration_s (or until a stop), and summarize.

    desc names the run on its progress bar. epipolar: estimate (and log) F even for a law
    that does not read it (None: only when it does; see build_servo_diagram)."""
    servo = build_servo_diagram(task, law, meshcat, epipolar)
    simulator = Simulator(servo.diagram)
    context = simulator.get_mutable_context()
    servo.set_initial_conditions(context, task.q0)
    watch = _Watch(servo, task, stop_after_converged_s)
    if servo.visualizer is not None:
        servo.visualizer.StartRecording(set_transforms_while_recording=True)
    status, message = None, ""
    wall0 = time.perf_counter()
    bar = tqdm(total=round(task.duration_s, 3), unit="sim s", disable=not progress, desc=desc,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]")
    T = task.period_s
    try:
        simulator.Initialize()
        # The watch checks at frame times k T only, so the simulator advances from frame
        # time to frame time and the watch looks at the context there (what a per-step
        # monitor sees at the step ending at k T) instead of a Python call per plant step.
        # The 0.1 s progress chunks stay step boundaries, exactly as they were.
        stopped = watch(context).severity() == EventStatus.Severity.kReachedTermination
        k, chunk_end = 1, min(task.duration_s, CHUNK_S)
        while not stopped and context.get_time() < task.duration_s - 1e-9:
            t_frame = k * T
            if t_frame <= chunk_end:
                target, k = t_frame, k + 1
            else:
                target = chunk_end
            if target >= chunk_end:
                chunk_end = min(task.duration_s, target + CHUNK_S)
            t_before = context.get_time()
            simulator.AdvanceTo(target)
            bar.update(context.get_time() - t_before)
            stopped = watch(context).severity() == EventStatus.Severity.kReachedTermination
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM (common.signals): keep what ran
        status = stop_status(e)
        how = "by the user" if status == INTERRUPTED else "by SIGTERM"
        message = f"{status} {how} at t = {context.get_time():.3f} s"
    except Exception as e:  # noqa: BLE001 - reported with its time, never crashed through
        status, message = ERROR, f"{type(e).__name__} at t = {context.get_time():.3f} s: {e}"
    finally:
        bar.close()
    wall = time.perf_counter() - wall0
    if status is None and watch.status is not None:
        status, message = watch.status, watch.message
    if servo.visualizer is not None:
        servo.visualizer.StopRecording()
        servo.visualizer.PublishRecording()
    logs = collect_logs(servo, context)
    metrics = summarize(task, logs, law.name, status, message, context.get_time(), wall,
                        kinematics or PumaKinematics())
    if servo.renderer is not None:  # the rendered camera: which engine, and why
        metrics["camera_renderer"] = servo.renderer.name
        metrics["camera_renderer_reason"] = servo.renderer.reason
        from simulation.render_camera import scene_look

        metrics["camera_look"] = scene_look(task.faults, task.camera_look).name
    return RunResult(metrics["status"], metrics["message"], context.get_time(), logs, metrics,
                     wall, servo)


def collect_logs(servo: ServoDiagram, root_context) -> dict[str, np.ndarray]:
    """Each logger's samples as arrays: '<name>_t' (T,) and '<name>' (T, n).

    Drake runs a periodic publish at t before the discrete updates at t, so a camera-rate
    logger's sample at k T holds frame k - 1 (and its sample at 0 repeats frame 0, taken at
    initialization). Those logs are re-stamped here: row k is frame k, taken at k T. A static
    target's pose (no system logs it) is its constant at the camera-rate samples.
    """
    logs = {}
    for bundle in servo.log_bundles:
        for name, (t, data) in bundle.read(root_context).items():
            if name == "uv" and servo.target_pose_constant is not None:
                logs["target_pose_t"] = t.copy()  # (the samples' own times, as logged)
                logs["target_pose"] = np.tile(servo.target_pose_constant, (len(t), 1))
            if name in servo.frame_loggers and len(t) > 1:
                t, data = t[1:] - servo.frame_period_s, data[1:]
            logs[f"{name}_t"] = t
            logs[name] = data
    if servo.estimator is not None:  # F and its status: of the logged frames (see below)
        epipolar_logs(servo, logs)
    if servo.pose_error is None:  # not in the loop: from the states at the frame times
        t = logs["uv_t"]
        rows = np.minimum(np.searchsorted(logs["state_t"], t - 1e-9), len(logs["state_t"]) - 1)
        logs["pose_error_t"] = t.copy()
        logs["pose_error"] = servo.camera_pose_errors(logs["state"][rows, :6],
                                                      logs["target_pose"][: len(t)])
    return logs


def epipolar_logs(servo: ServoDiagram, logs: dict[str, np.ndarray]) -> None:
    """Add the 'fundamental' (K, 9) and 'epipolar_status' (K, 4) logs to `logs`: the
    estimator's F of each logged frame (its uv and visible, the desired features), computed
    by the same function on the same numbers as the loop's EpipolarEstimator, which computes
    it only when the law reads it; then the law fills in its records of F for the frames
    whose F it did not read (`complete_deferred_epipolar`, e.g. RIVES's phase 3)."""
    n = servo.estimator.N
    uv, visible, t = logs["uv"], logs["visible"], logs["uv_t"]
    uv_desired = servo.estimator.uv_desired
    F, status = np.zeros((len(t), 9)), np.zeros((len(t), len(EPIPOLAR_STATUS)))
    for k in range(len(t)):
        Fk, _, _, status[k] = estimate_epipolar_unchecked(uv[k].reshape(n, 2), uv_desired,
                                                          visible[k] > 0.5)
        F[k] = Fk.reshape(9)
    logs["epipolar_status_t"], logs["epipolar_status"] = t.copy(), status
    logs["fundamental_t"], logs["fundamental"] = t.copy(), F
    complete = getattr(servo.controller.law, "complete_deferred_epipolar", None)
    if complete is not None and len(t) > 1:
        complete(uv, visible, uv_desired, F, status, logs["memory"], logs["diagnostics"])


def summarize(
    task: ServoTask,
    logs: dict[str, np.ndarray],
    controller: str,
    status: str | None,
    message: str,
    end_time_s: float,
    wall_time_s: float,
    kinematics: PumaKinematics,
) -> dict:
    """The metrics.json content for one run."""
    t = logs["uv_t"]
    err = feature_error_px(logs["uv"], task.uv_desired, logs["visible"])
    if len(err) == 0:
        err = np.array([np.inf])
        t = np.array([0.0])
    t_conv = time_to_converge(t, err, task.converge_px)
    final = float(err[-1])
    converged = bool(final < task.converge_px) and status in (None, CONVERGED)
    t_first = first_below(t, err, task.converge_px)
    moving = task.target.motion != "static"
    lag = tracking_lag_px(t, err, TRACKING_WINDOW) if moving else None
    if status is None:
        if converged:
            status = CONVERGED
            message = message or f"held below {task.converge_px} px to the end"
        elif moving and np.isfinite(final):
            status = TRACKING
            message = (f"following the moving target, lag <= {lag:.2f} px over the last "
                       f"{100 * TRACKING_WINDOW:.0f} % of the run")
        else:
            status = NOT_CONVERGED
            message = message or f"did not reach {task.converge_px} px in {task.duration_s} s"
    q, v = logs["state"][:, :6], logs["state"][:, 6:]
    tau_req = logs["torque_requested"]
    limits = JOINT_LIMITS_RAD
    effort = task.faults.torque_limit_scale * EFFORT_LIMITS
    saturated = np.any(np.abs(tau_req) > effort[None] - 1e-9, axis=1)
    diag = logs["diagnostics"]
    # Camera positions at the camera rate, from the logged joint positions.
    state_t = logs["state_t"]
    step = max(1, int(round(task.period_s / np.min(np.diff(state_t))))) if len(state_t) > 1 else 1
    cam_path = camera_positions(kinematics, q, step)
    frames_to_converge = None if t_conv is None else int(round(t_conv / task.period_s))
    return {
        "status": status,
        "message": message,
        "converged": converged,
        "final_feature_error_px": final,
        "initial_feature_error_px": float(err[0]),
        "time_to_converge_s": t_conv,  # from then on below converge_px to the end
        "first_below_threshold_s": t_first,  # first frame below converge_px
        "converge_px": float(task.converge_px),
        "tracking_lag_px": lag,  # moving target: max error over the last half (else None)
        "iterations": frames_to_converge,
        "frames": int(len(t)),
        "peak_torque_Nm": _max_abs(logs["torque"]),
        "torque_saturation_fraction": float(np.mean(saturated)) if len(saturated) else 0.0,
        "peak_joint_speed_rad_s": _max_abs(v),
        "velocity_limit_exceeded": bool(np.any(np.abs(v) > VELOCITY_LIMITS[None])),
        "joint_limit_violated": bool(np.any((q < limits[:, 0]) | (q > limits[:, 1]))),
        "camera_path_length_m": path_length(cam_path),
        # How far the camera backed away along its optical axis (IBVS's retreat), m.
        "max_camera_retreat_m": max(0.0, -float(np.min(logs["pose_error"][:, 2], initial=0.0))),
        "max_jacobian_condition": _max_abs(diag[:, DIAG_INDEX["jacobian_condition"]]),
        "max_damping": _max_abs(diag[:, DIAG_INDEX["damping"]]),
        "faults": {**first_fault_times(logs["diagnostics_t"], diag),
                   **event_times(logs["torque_requested_t"], {"torque_saturated": saturated}),
                   **event_times(state_t, {
                       "joint_limit_exceeded": np.any((q < limits[:, 0]) | (q > limits[:, 1]),
                                                      axis=1),
                       "velocity_limit_exceeded": np.any(np.abs(v) > VELOCITY_LIMITS[None],
                                                         axis=1)})},
        "end_time_s": float(end_time_s),
        "wall_time_s": float(wall_time_s),
        "real_time_factor": float(end_time_s / wall_time_s) if wall_time_s > 0 else None,
        "controller": controller,
        "seed": int(task.seed),
        # What the controller received as depths (sensing.depth) and how far from the truth.
        "sensing_depth": task.sensing.depth,
        "depth_relative_error": received_depth_error(logs, task.sensing.depth),
        # The rendered camera's own depths of the marks (depth image or the marks' size),
        # whatever the law received (None with the projected camera).
        "detected_depth_relative_error": detected_depth_error(logs),
        "depth_estimate_failed_frames": int(np.sum(logs["depth_status"][:, 0] < 0.5))
        if task.sensing.depth == "estimated" and "depth_status" in logs else None,
    }



def _max_abs(x: np.ndarray) -> float:
    """max |x|, 0 for an empty log (a run that stopped before its first sample)."""
    return float(np.max(np.abs(x))) if np.size(x) else 0.0
