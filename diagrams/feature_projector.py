"""`CameraFeatureProjector`: the eye-in-hand camera, sampling the target's marks.

Inputs   body_poses (the plant's body poses, abstract), X_WT (target pose, abstract)
Outputs  uv (2N px, rows u1 v1 u2 v2 ...), depth (N m), visible (N, 1 = in view and in front)

A frame is taken every 1/rate_hz s and held until the next one, as a real camera does.
Camera faults are modelled here: seeded pixel noise (px), latency (whole frames), and frame
dropout (probability that a frame is not delivered; the last one is held).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from common import seeds
from diagrams.ports import (
    camera_pose_from_body_poses,
    check_port_value,
    declare_state_outputs,
)
from vision.camera import PinholeCamera
from vision.marks import measure_marks


class CameraFeatureProjector(LeafSystem):
    def __init__(
        self,
        camera: PinholeCamera,
        p_TM: np.ndarray,
        camera_body_index: BodyIndex,
        X_BC: np.ndarray,
        rate_hz: float,
        noise_px: float = 0.0,
        latency_frames: int = 0,
        dropout: float = 0.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.set_name("camera_feature_projector")
        self.camera = camera
        self.p_TM = np.asarray(p_TM, dtype=float)
        self.N = self.p_TM.shape[0]
        self.camera_body_index = camera_body_index
        self.X_BC = np.asarray(X_BC, dtype=float)
        self.period_s = 1.0 / rate_hz
        self.noise_px = float(noise_px)
        self.latency = int(latency_frames)
        self.dropout = float(dropout)
        self.seed = int(seed)

        self.body_poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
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
        """Camera pose in world (4x4) from the plant's body poses."""
        return camera_pose_from_body_poses(
            self.body_poses_port, context, self.camera_body_index, self.X_BC
        )

    def take_frame(self, context: Context, frame_index: int) -> np.ndarray:
        """One measured frame [uv (2N), Z (N), visible (N)] with seeded noise."""
        X_WT = check_port_value(self, self.target_pose_port, context,
                                self.target_pose_port.Eval(context).GetAsMatrix4())
        X_WC = check_port_value(self, self.body_poses_port, context, self.X_WC(context))
        uv, Z, visible = measure_marks(
            self.camera, X_WC, X_WT, self.p_TM, self.noise_px, self.seed, frame_index,
        )
        return np.concatenate([uv.reshape(-1), Z, visible.astype(float)])

    def _frame_index(self, context: Context) -> int:
        return int(round(context.get_time() / self.period_s))

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        frame = self.take_frame(context, 0)
        self._store(discrete_state, np.tile(frame, self.latency + 1) if self.latency else None,
                    frame)

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        k = self._frame_index(context)
        dropped = self.dropout > 0.0 and (
            np.random.default_rng(seeds.dropout(self.seed, k)).random() < self.dropout
        )
        # A dropped frame is never delivered: its slot repeats the last delivered frame, and
        # the frames already in the latency pipeline move on as usual.
        if not self.latency:
            if not dropped:  # (dropped: the outputs, pre-set to the current state, stay)
                self._store(discrete_state, None, self.take_frame(context, k))
            return
        buffer = context.get_discrete_state(self._buffer).get_value()
        frame = buffer[: self._frame_size].copy() if dropped else self.take_frame(context, k)
        # buffer[0] is the newest frame; the output is the frame `latency` samples old.
        shifted = np.concatenate([frame, buffer[: -self._frame_size]])
        self._store(discrete_state, shifted, shifted[-self._frame_size:])

    def _store(self, discrete_state: DiscreteValues, buffer: np.ndarray | None,
               out: np.ndarray) -> None:
        """Write the frame buffer (with latency) and the delivered frame
        out = [uv (2N), Z (N), visible (N)]."""
        n = self.N
        if buffer is not None:
            discrete_state.get_mutable_vector(self._buffer).SetFromVector(buffer)
        discrete_state.get_mutable_vector(self._uv).SetFromVector(out[: 2 * n])
        discrete_state.get_mutable_vector(self._depth).SetFromVector(out[2 * n : 3 * n])
        discrete_state.get_mutable_vector(self._visible).SetFromVector(out[3 * n :])

