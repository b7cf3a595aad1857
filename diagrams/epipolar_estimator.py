"""`EpipolarEstimator`: the fundamental matrix between the current and the desired view.

Inputs   uv (2N px, current), uv_desired (2N px; given at construction: not read, left
         unconnected), visible (N)
Outputs  fundamental (9, row-major, uv_desired^T F uv = 0, ||F|| = 1),
         epipole_current, epipole_desired (3 each, homogeneous unit vectors: an epipole at
         infinity has a zero last entry, so nothing is ever NaN),
         status (vision.epipolar_estimate.EPIPOLAR_STATUS: valid, degeneracy, residual_px,
         num_points)

The outputs are the estimate (normalized 8-point, vision.epipolar_estimate) of the inputs
as they are: computed when a port is read, once per new frame (Drake caches them until an
input changes; the four ports share one estimate, a cache entry), and never when nobody
reads them. In the loop the camera's frame is held between samples, so the controller
reading F one plant step after the sample gets the estimate of that frame, and a law that
does not read F in a frame (controllers.base.reads_fundamental, e.g. RIVES's phase 3)
costs no estimate. Degenerate geometry, such as the zero baseline at the goal, is reported
with valid = 0 and F = 0, never as NaN.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, ValueProducer

from diagrams.ports import constant_features, read_finite_inputs
from vision.epipolar_estimate import EPIPOLAR_STATUS, estimate_epipolar_unchecked


class EpipolarEstimator(LeafSystem):
    def __init__(self, num_points: int, uv_desired: np.ndarray | None = None) -> None:
        """uv_desired (N, 2) px: the desired features, a constant (the input is not read)."""
        super().__init__()
        self.set_name("epipolar_estimator")
        n = num_points
        self.N = n
        self.uv_port = self.DeclareVectorInputPort("uv", 2 * n)
        self.uv_desired_port = self.DeclareVectorInputPort("uv_desired", 2 * n)
        self.visible_port = self.DeclareVectorInputPort("visible", n)
        self._uv_desired = constant_features(self, uv_desired, n)
        self._inputs = [self.uv_port, self.uv_desired_port, self.visible_port]
        if self._uv_desired is not None:
            self._inputs = [self.uv_port, self.visible_port]
        # The estimate of the frame (F (9,), e_cur, e_des, status), computed when first read
        # and kept by Drake's cache until an input changes: the four ports share it.
        inputs = {self.input_port_ticket(p.get_index()) for p in self._inputs}
        self._estimate = self.DeclareCacheEntry(
            "epipolar estimate", ValueProducer(allocate=lambda: AbstractValue.Make(()),
                                               calc=self._calc_estimate),
            prerequisites_of_calc=inputs)
        ticket = {self._estimate.ticket()}
        ports = {}
        for i, (name, size) in enumerate((("fundamental", 9), ("epipole_current", 3),
                                          ("epipole_desired", 3),
                                          ("status", len(EPIPOLAR_STATUS)))):
            ports[name] = self.DeclareVectorOutputPort(
                name, BasicVector(size), self._calc(i), prerequisites_of_calc=ticket)
        self.fundamental_port = ports["fundamental"]
        self.epipole_current_port = ports["epipole_current"]
        self.epipole_desired_port = ports["epipole_desired"]
        self.status_port = ports["status"]

    @property
    def uv_desired(self) -> np.ndarray | None:
        """The desired features (N, 2) px given at construction (None: read from the input)."""
        return self._uv_desired

    def estimate(self, context: Context) -> tuple[np.ndarray, ...]:
        """(F (9,), e_cur (3,), e_des (3,), status (4,)) of the inputs now (checked finite)."""
        return self._estimate.Eval(context)

    def _calc_estimate(self, context: Context, value: AbstractValue) -> None:
        n = self.N
        values = read_finite_inputs(self, self._inputs, context)
        if self._uv_desired is None:
            uv, uv_d, vis = values
            uv_d = uv_d.reshape(n, 2)
        else:
            (uv, vis), uv_d = values, self._uv_desired
        F, e_cur, e_des, status = estimate_epipolar_unchecked(uv.reshape(n, 2), uv_d, vis > 0.5)
        value.set_value((F.reshape(9), e_cur, e_des, status))

    def _calc(self, i: int):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetFromVector(self._estimate.Eval(context)[i])

        return calc
