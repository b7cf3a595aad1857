"""`CameraFeatureProjector`: the eye-in-hand camera, sampling the target's marks.

Inputs   robot_state (12: the arm's [q (rad); v (rad/s)], the plant's state output), X_WT
         (target pose, abstract; not read, and left unconnected, when a static target's X_WT
         is given at construction)
Outputs  uv (2N px, rows u1 v1 u2 v2 ...), depth (N m), visible (N, 1 = in view and in front)

The camera pose X_WC is the arm's joint chain to the camera frame at q (a
models.kinematics.RevoluteChain read from the plant: the plant's own kinematics, in one
compiled call). A frame is taken every 1/rate_hz s and held until the next one, as a real
camera does.
The frame faults (seeded pixel noise, latency in whole frames, dropout: a frame not delivered,
the last one held) act through vision.frame_pipeline.advance_frames, the one pipeline the
MarkDetector and the kinematic path use too.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from diagrams.ports import camera_pose_from_state, check_port_value, declare_state_outputs
from models.kinematics import RevoluteChain
from vision.camera import PinholeCamera
from vision.errors import NonFiniteInputError as VisionNonFiniteError
from vision.frame_pipeline import FrameFaults, advance_frames, initial_frames
from vision.marks import marks_in_world, project_marks_frame, split_frame


class CameraFeatureProjector(LeafSystem):
    def __init__(
        self,
        camera: PinholeCamera,
        p_TM: np.ndarray,
        camera_chain: RevoluteChain,
        rate_hz: float,
        noise_px: float = 0.0,
        latency_frames: int = 0,
        dropout: float = 0.0,
        seed: int = 0,
        X_WT: np.ndarray | None = None,
    ) -> None:
        """camera_chain: the arm's chain world -> camera frame C (RevoluteChain.of_plant);
        p_TM (N, 3) m: the marks in the target frame T; X_WT (4x4): a static target's pose
        (the X_WT input is then not read)."""
        super().__init__()
        self.set_name("camera_feature_projector")
        self.camera = camera
        self.p_TM = np.asarray(p_TM, dtype=float)
        self.N = self.p_TM.shape[0]
        self.camera_chain = camera_chain
        self.period_s = 1.0 / rate_hz
        self.faults = FrameFaults(float(noise_px), int(latency_frames), float(dropout), int(seed))
        self.latency = self.faults.latency_frames
        self.seed = self.faults.seed
        self._no_buffer = np.zeros(0)
        self._faultless = self.faults == FrameFaults(seed=self.faults.seed)
        # (X_WT's bytes, p_WM (N, 3)): the marks in W of the last target pose (a pure memo).
        self._marks: tuple[bytes, np.ndarray] = (b"", np.zeros((0, 3)))
        self._static_X_WT = None
        if X_WT is not None:
            X_WT = np.array(X_WT, dtype=float)
            if X_WT.shape != (4, 4) or not np.isfinite(X_WT).all():
                raise ValueError(f"{self.get_name()}: X_WT must be a finite 4x4 pose")
            self._static_X_WT = X_WT
            self._marks = (X_WT.tobytes(), marks_in_world(X_WT, self.p_TM))

        self.robot_state_port = self.DeclareVectorInputPort("robot_state", 12)
        self.target_pose_port = self.DeclareAbstractInputPort(
            "X_WT", AbstractValue.Make(RigidTransform())
        )
        n = self.N
        self._frame_size = 4 * n  # uv (2N), Z (N), visible (N)
        # With latency, the frames taken, newest first (latency + 1 of them); the delivered
        # frame (the oldest, `latency` samples old) is in the output states uv, depth, visible.
        self._buffer = self.DeclareDiscreteState(
            BasicVector(np.zeros(self._frame_size * (self.latency + 1)))) if self.latency else None
        groups, ports = declare_state_outputs(
            self, {"uv": np.zeros(2 * n), "depth": np.zeros(n), "visible": np.zeros(n)})
        self._uv, self._depth, self._visible = groups.values()
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, 0.0, self._sample)
        self.uv_port, self.depth_port, self.visible_port = ports.values()

    def X_WC(self, context: Context) -> np.ndarray:
        """Camera pose in world (4x4) at the arm's joint positions (not checked)."""
        return camera_pose_from_state(self.robot_state_port, context, self.camera_chain)

    def capture(self, context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The exact projection of the marks now: (uv (N, 2) px, Z (N,) m, visible (N,))."""
        return split_frame(self.capture_frame(context), self.N)

    def capture_frame(self, context: Context) -> np.ndarray:
        """capture as one frame vector (4N,) = [uv (2N) px, Z (N) m, visible (N) 1/0]."""
        X_WC = self.X_WC(context)
        if self._static_X_WT is None:
            X_WT = self.target_pose_port.Eval(context).GetAsMatrix4()
            key = X_WT.tobytes()
            if key != self._marks[0]:  # the marks in W, kept while the target does not move
                if not np.isfinite(X_WT).all():  # (a kept pose was finite)
                    check_port_value(self, self.target_pose_port, context, X_WT)  # names it
                self._marks = (key, marks_in_world(X_WT, self.p_TM))
        try:  # (a non-finite q makes the projection non-finite: checked only then)
            return project_marks_frame(self.camera, X_WC, self._marks[1])
        except VisionNonFiniteError:  # names the port (and the bad entries of the state)
            check_port_value(self, self.robot_state_port, context,
                             self.robot_state_port.Eval(context))
            raise

    def _frame_index(self, context: Context) -> int:
        return int(round(context.get_time() / self.period_s))

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        buffer, frame = initial_frames(lambda: self.capture(context), self.camera, self.faults)
        self._store(discrete_state, buffer if self.latency else None, frame)

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        if self._faultless:  # the frame as taken (what advance_frames returns without faults)
            self._store(discrete_state, None, self.capture_frame(context))
            return
        k = self._frame_index(context)
        if self.latency:
            buffer = context.get_discrete_state(self._buffer).get_value()
        elif self.faults.dropout > 0.0:  # the buffer is the delivered frame itself
            buffer = np.concatenate([context.get_discrete_state(g).get_value()
                                     for g in (self._uv, self._depth, self._visible)])
        else:  # (never read: no frame is dropped and none is held back)
            buffer = self._no_buffer
        buffer, frame = advance_frames(buffer, k, lambda: self.capture(context), self.camera,
                                       self.faults)
        self._store(discrete_state, buffer if self.latency else None, frame)

    def _store(self, discrete_state: DiscreteValues, buffer: np.ndarray | None,
               out: np.ndarray) -> None:
        """Write the frame buffer (with latency) and the delivered frame
        out = [uv (2N), Z (N), visible (N)]."""
        n = self.N
        if buffer is not None:
            discrete_state.set_value(self._buffer, buffer)
        discrete_state.set_value(self._uv, out[: 2 * n])
        discrete_state.set_value(self._depth, out[2 * n : 3 * n])
        discrete_state.set_value(self._visible, out[3 * n :])

