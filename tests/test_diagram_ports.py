"""The port helpers of diagrams/ports.py, on a real LeafSystem of the diagram."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.epipolar_estimator import EpipolarEstimator
from diagrams.ports import NonFiniteInputError, check_port_value


def test_check_port_value_returns_a_float_array_and_refuses_nan_naming_system_port_time():
    est = EpipolarEstimator(8)
    ctx = est.CreateDefaultContext()
    for name, size in (("uv", 16), ("uv_desired", 16), ("visible", 8)):
        est.GetInputPort(name).FixValue(ctx, np.ones(size))
    Simulator(est, ctx).AdvanceTo(0.03)  # the error names this time
    # An integer value (e.g. a pose given as integers) comes back as floats, unchanged.
    out = check_port_value(est, est.uv_port, ctx, [[1, 0], [0, 2]])
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [[1.0, 0.0], [0.0, 2.0]])
    for bad in ([0.0, np.nan, 1.0], [np.inf, 0.0]):
        with pytest.raises(NonFiniteInputError,
                           match="epipolar_estimator: input port 'uv'.*t = 0.0300 s"):
            check_port_value(est, est.uv_port, ctx, bad)
