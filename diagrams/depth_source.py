"""`DepthSource`: the depths the controller receives with each delivered frame.

Inputs   uv (2N px), depth (N m, the frame's own: the projector's exact depths or the rendered
         camera's measured ones), visible (N, 0/1), all of the delivered frame
Outputs  depth (N m, what the controller uses), depth_status (vision.depth_source.DEPTH_STATUS:
         estimate_ok, rms_px, n_used)

A thin wrapper of vision.depth_source.sense_depth (``sensing.depth``: true | desired |
estimated | measured, then the depth fault), the function the kinematic path calls too. It
runs at the camera rate just after the camera's sample (the offset is the caller's); the
estimated source keeps its warm start (the last good pose X_CT) in the state.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from diagrams.ports import declare_state_outputs, read_finite_inputs
from vision.depth_source import (
    DEPTH_STATUS,
    DepthSourceConfig,
    initial_pose_memory,
    sense_depth,
)


class DepthSource(LeafSystem):
    def __init__(self, config: DepthSourceConfig, num_points: int, period_s: float,
                 offset_s: float) -> None:
        super().__init__()
        self.set_name("depth_source")
        self.config = config
        n = self.N = int(num_points)
        self.uv_port = self.DeclareVectorInputPort("uv", 2 * n)
        self.frame_depth_port = self.DeclareVectorInputPort("frame_depth", n)
        self.visible_port = self.DeclareVectorInputPort("visible", n)
        groups, ports = declare_state_outputs(self, {
            "depth": np.zeros(n), "depth_status": np.zeros(len(DEPTH_STATUS)),
            "pose_memory": initial_pose_memory()})
        self._depth, self._status, self._memory = groups.values()
        self.depth_port = ports["depth"]
        self.status_port = ports["depth_status"]
        self._inputs = [self.uv_port, self.frame_depth_port, self.visible_port]
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        uv, Z, vis = read_finite_inputs(self, self._inputs, context)
        memory = context.get_discrete_state(self._memory).get_value()
        Z_out, memory, status = sense_depth(self.config, uv.reshape(self.N, 2), Z, vis > 0.5,
                                            memory)
        discrete_state.set_value(self._depth, Z_out)
        discrete_state.set_value(self._status, status)
        discrete_state.set_value(self._memory, memory)
