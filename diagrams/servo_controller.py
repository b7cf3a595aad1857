"""`VisualServoController`: the one LeafSystem that wraps any servo law.

Every controller (ibvs, rives, ann) has these ports, so a diagram swaps them by name:

inputs   uv (2N px), uv_desired (2N px), depth (N m), visible (N, 0/1),
         fundamental (9, row-major F with uv_desired^T F uv = 0), epipolar_status (4),
         robot_state (12: q rad, v rad/s), camera_pose_error (6, ground truth)
         (fundamental, epipolar_status and camera_pose_error are optional: left unconnected,
         for a law that does not read them, the law sees F = 0, not valid, and a zero pose
         error; so the diagram needs no constant source for them; uv_desired given at
         construction is not read, and left unconnected, likewise)
outputs  joint_velocity_command (6 rad/s, held between frames), diagnostics (see
         controllers.base.DIAGNOSTICS), memory (the law's memory_size() floats)

A law that reads F may say frame by frame that the next command does not
(`controllers.base.reads_fundamental(law, memory)`, e.g. RIVES's phase 3): with
`defer_fundamental` the controller then does not read the fundamental and epipolar_status
inputs for that frame, so a lazily computed estimate (diagrams.epipolar_estimator) is not
computed at all, and the law sees Observation.epipolar_deferred (the loop fills in the
law's record of F after the run). The first frame always reads them.

The law runs in a periodic discrete update at the camera rate. Its offset defaults to one
plant step after the camera's sample, so the command uses the frame just taken.
`boundary_offset_s` adds a no-op periodic publish at that offset: a simulator step boundary
where a system left out of the diagram (the EpipolarEstimator, for a law that does not read
F) would have had its update, so that the integration of the continuous command filter, and
with it the trajectory, is exactly that of the loop with the system.
"""

from __future__ import annotations

import itertools

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from controllers.base import (
    DIAGNOSTICS,
    EPIPOLAR_VALID,
    Fault,
    Observation,
    ServoLaw,
    add_fault,
    finite_or_zero,
    needs_fundamental,
)
from diagrams.ports import constant_features, declare_state_outputs, read_finite_inputs
from vision.epipolar_estimate import EPIPOLAR_STATUS


class VisualServoController(LeafSystem):
    def __init__(self, law: ServoLaw, num_points: int, offset_s: float = 1e-3,
                 boundary_offset_s: float | None = None,
                 uv_desired: np.ndarray | None = None,
                 defer_fundamental: bool = False) -> None:
        """uv_desired (N, 2) px: the desired features, a constant (the input is not read).
        defer_fundamental: skip F for the frames whose law says it does not read it (for a
        diagram that fills in the law's records of F after the run, simulation.servo)."""
        super().__init__()
        self.law = law
        self.N = num_points
        self.set_name(f"{law.name}_controller")
        n = num_points
        self.uv_port = self.DeclareVectorInputPort("uv", 2 * n)
        self.uv_desired_port = self.DeclareVectorInputPort("uv_desired", 2 * n)
        self.depth_port = self.DeclareVectorInputPort("depth", n)
        self.visible_port = self.DeclareVectorInputPort("visible", n)
        self.fundamental_port = self.DeclareVectorInputPort("fundamental", 9)
        self.epipolar_status_port = self.DeclareVectorInputPort(
            "epipolar_status", len(EPIPOLAR_STATUS)
        )
        self.robot_state_port = self.DeclareVectorInputPort("robot_state", 12)
        self.pose_error_port = self.DeclareVectorInputPort("camera_pose_error", 6)

        self._m = law.memory_size()
        self._d = len(DIAGNOSTICS)
        # The outputs are discrete states [qdot], [memory], [diagnostics], copied to their
        # ports in C++; the memory (e.g. RIVES's phase and epipolar error) is logged for the
        # reports.
        groups, ports = declare_state_outputs(self, {
            "joint_velocity_command": np.zeros(6), "memory": law.initial_memory(),
            "diagnostics": np.zeros(self._d)})
        self._command, self._memory, self._diagnostics = groups.values()
        self.DeclarePeriodicDiscreteUpdateEvent(law.period_s, offset_s, self._update)
        if boundary_offset_s is not None:
            self.DeclarePeriodicPublishEvent(law.period_s, boundary_offset_s, self._boundary)
        self.command_port = ports["joint_velocity_command"]
        self.memory_port = ports["memory"]
        self.diagnostics_port = ports["diagnostics"]
        self._uv_desired = constant_features(self, uv_desired, num_points)
        required = [self.uv_port, self.uv_desired_port, self.depth_port, self.visible_port,
                    self.robot_state_port]
        if self._uv_desired is not None:
            required.remove(self.uv_desired_port)
        # The optional inputs and what the law sees when one is not connected (read-only),
        # and the ports read for each combination of them connected.
        self._optional_ports = (self.fundamental_port, self.epipolar_status_port,
                                self.pose_error_port)
        self._defaults = (np.zeros(9), np.zeros(len(EPIPOLAR_STATUS)), np.zeros(6))
        for default in self._defaults:
            default.setflags(write=False)
        # The law's per-frame say on F (None: it reads F on every frame, or on none).
        self._reads_fundamental = getattr(law, "reads_fundamental", None) \
            if needs_fundamental(law) and defer_fundamental else None
        self._first_update_s = offset_s + 0.5 * law.period_s  # (before the second frame)
        self._ports_when = {
            c: required + [p for p, ci in zip(self._optional_ports, c, strict=True) if ci]
            for c in itertools.product((False, True), repeat=3)}

    def _boundary(self, context: Context) -> None:
        """Nothing: the event only makes the simulator stop at its time (see the module)."""

    def set_memory(self, context: Context, memory: np.ndarray) -> None:
        """Start the law from `memory` (e.g. a RIVES phase) instead of its initial memory."""
        context.SetDiscreteState(self._memory, np.asarray(memory, dtype=float))

    def observation(self, context: Context, memory: np.ndarray | None = None) -> Observation:
        """Read and check every input (a non-finite value raises, naming port and system);
        an unconnected optional input is its default (F = 0, not valid; zero pose error).
        memory: the law's memory, if its `reads_fundamental` is to decide whether F is read
        (not read: F = 0, not valid, epipolar_deferred)."""
        F_port, status_port, pose_port = self._optional_ports
        deferred = (memory is not None and self._reads_fundamental is not None
                    and context.get_time() > self._first_update_s
                    and not self._reads_fundamental(memory))
        if deferred:
            connected = (False, False, pose_port.HasValue(context))
        else:
            connected = (F_port.HasValue(context), status_port.HasValue(context),
                         pose_port.HasValue(context))
        values = read_finite_inputs(self, self._ports_when[connected], context)
        if self._uv_desired is None:
            uv, uv_d, depth, visible, x = values[:5]
            uv_d = uv_d.reshape(self.N, 2)
            given = iter(values[5:])
        else:
            uv, depth, visible, x = values[:4]
            uv_d = self._uv_desired
            given = iter(values[4:])
        F, status, pose_error = (next(given) if c else default for c, default in
                                 zip(connected, self._defaults, strict=True))
        n = self.N
        return Observation(
            uv=uv.reshape(n, 2),
            uv_desired=uv_d,
            Z=depth,
            visible=visible > 0.5,
            q=x[:6],
            v=x[6:],
            F=F.reshape(3, 3),
            epipolar_valid=bool(status[EPIPOLAR_VALID] > 0.5),
            camera_pose_error=pose_error,
            t=context.get_time(),
            qdot_prev=context.get_discrete_state(self._command).get_value().copy(),
            epipolar_deferred=deferred,
        )

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        memory = context.get_discrete_state(self._memory).get_value()
        cmd = self.law.command(self.observation(context, memory), memory.copy())
        # Whatever the law, a non-finite command never reaches the arm: zero rates, the old
        # memory and the NONFINITE flag (the run monitor stops on it, naming the time).
        diagnostics = np.array(cmd.diagnostics, dtype=float)
        qdot = finite_or_zero(np.asarray(cmd.qdot, dtype=float), diagnostics)
        new_memory = np.asarray(cmd.memory, dtype=float)
        if not np.isfinite(new_memory).all():
            new_memory = memory
            add_fault(diagnostics, Fault.NONFINITE)
        discrete_state.set_value(self._command, qdot)
        if self._m:
            discrete_state.set_value(self._memory, new_memory)
        discrete_state.set_value(self._diagnostics, diagnostics)

