"""`EpipolarEstimator`: the fundamental matrix between the current and the desired view.

Inputs   uv (2N px, current), uv_desired (2N px; given at construction: not read, left
         unconnected), visible (N)
Outputs  fundamental (9, row-major, uv_desired^T F uv = 0, ||F|| = 1),
         epipole_current, epipole_desired (3 each, homogeneous unit vectors: an epipole at
         infinity has a zero last entry, so nothing is ever NaN),
         status (diagrams.ports.EPIPOLAR_STATUS: valid, degeneracy, residual_px, num_points)

The estimate (normalized 8-point, vision.epipolar) runs at the camera rate just after the
camera samples. Degenerate geometry, such as the zero baseline at the goal, is reported with
valid = 0 and F = 0, never as NaN.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from diagrams.ports import declare_state_outputs, read_finite_inputs
from vision.epipolar_estimate import EPIPOLAR_STATUS, estimate_epipolar_unchecked


class EpipolarEstimator(LeafSystem):
    def __init__(self, num_points: int, period_s: float, offset_s: float = 5e-4,
                 uv_desired: np.ndarray | None = None) -> None:
        """uv_desired (N, 2) px: the desired features, a constant (the input is not read)."""
        super().__init__()
        self.set_name("epipolar_estimator")
        n = num_points
        self.N = n
        self.uv_port = self.DeclareVectorInputPort("uv", 2 * n)
        self.uv_desired_port = self.DeclareVectorInputPort("uv_desired", 2 * n)
        self.visible_port = self.DeclareVectorInputPort("visible", n)
        ns = len(EPIPOLAR_STATUS)
        self._groups, ports = declare_state_outputs(self, {
            "fundamental": np.zeros(9), "epipole_current": np.zeros(3),
            "epipole_desired": np.zeros(3), "status": np.zeros(ns)})
        self._uv_desired = None
        self._inputs = [self.uv_port, self.uv_desired_port, self.visible_port]
        if uv_desired is not None:
            self._uv_desired = np.array(uv_desired, dtype=float).reshape(n, 2)
            if not np.isfinite(self._uv_desired).all():
                raise ValueError(f"{self.get_name()}: uv_desired must be finite")
            self._uv_desired.setflags(write=False)
            self._inputs = [self.uv_port, self.visible_port]
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        self.fundamental_port = ports["fundamental"]
        self.epipole_current_port = ports["epipole_current"]
        self.epipole_desired_port = ports["epipole_desired"]
        self.status_port = ports["status"]

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        n = self.N
        if self._uv_desired is None:
            uv, uv_d, vis = read_finite_inputs(self, self._inputs, context)
            uv_d = uv_d.reshape(n, 2)
        else:
            (uv, vis), uv_d = read_finite_inputs(self, self._inputs, context), self._uv_desired
        F, e_cur, e_des, status = estimate_epipolar_unchecked(uv.reshape(n, 2), uv_d, vis > 0.5)
        g = self._groups
        discrete_state.set_value(g["fundamental"], F.reshape(9))
        discrete_state.set_value(g["epipole_current"], e_cur)
        discrete_state.set_value(g["epipole_desired"], e_des)
        discrete_state.set_value(g["status"], status)
