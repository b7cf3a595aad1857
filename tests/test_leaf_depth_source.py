"""The `DepthSource` LeafSystem built alone: every input fixed, every output checked against
hand-computed depths (the frame's own, the desired ones, a known pose's mark depths z of
p_C = R p_T + t), its update at the camera sample's offset, the pose it keeps in its state
for the next frame, and a non-finite input named with the system, the port and the time."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from scipy.spatial.transform import Rotation

from diagrams.depth_source import DepthSource
from diagrams.ports import NonFiniteInputError
from models.target import target_marks
from vision.camera import PinholeCamera
from vision.depth_source import DepthSourceConfig

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
P_TM = target_marks(np.array([0.14, 0.10, 0.08]))
N = len(P_TM)
PERIOD, OFFSET = 0.02, 1e-3
Z_DESIRED = np.linspace(0.40, 0.47, N)


def _view(rotvec, t):
    """uv (N, 2) px and z (N,) m of the marks seen from a known pose X_CT, by hand."""
    p_C = P_TM @ Rotation.from_rotvec(rotvec).as_matrix().T + np.asarray(t)
    uv = np.column_stack([800.0 * p_C[:, 0] / p_C[:, 2] + 320.0,
                          800.0 * p_C[:, 1] / p_C[:, 2] + 240.0])
    return uv, p_C[:, 2]


def _system(source, depth_error=0.0):
    cfg = DepthSourceConfig(source, depth_error, Z_DESIRED, P_TM if source == "estimated"
                            else None, CAM if source == "estimated" else None)
    sys = DepthSource(cfg, N, PERIOD, OFFSET)
    ctx = sys.CreateDefaultContext()
    return sys, ctx, Simulator(sys, ctx)


def _fix(sys, ctx, uv, Z, visible):
    sys.uv_port.FixValue(ctx, np.asarray(uv, float).reshape(-1))
    sys.frame_depth_port.FixValue(ctx, np.asarray(Z, float))
    sys.visible_port.FixValue(ctx, np.asarray(visible, float))


def _out(sys, ctx):
    return sys.depth_port.Eval(ctx), sys.status_port.Eval(ctx)


@pytest.mark.parametrize("source, depth_error, expected", [
    ("true", 0.0, "frame"), ("true", 0.1, "frame"), ("desired", 0.0, "desired"),
    ("desired", -0.2, "desired")])
def test_true_and_desired_sources_at_the_camera_offset(source, depth_error, expected):
    """Zeros until the first update at OFFSET; then the frame's depths (true) or Z* (desired),
    scaled by 1 + depth_error, whatever the other input says; the status stays zero."""
    sys, ctx, sim = _system(source, depth_error)
    uv, Z = _view([0.1, -0.2, 0.3], [0.01, -0.02, 0.45])
    _fix(sys, ctx, uv, Z, np.ones(N))
    sim.AdvanceTo(0.5 * OFFSET)
    depth, status = _out(sys, ctx)
    np.testing.assert_array_equal(depth, np.zeros(N))
    sim.AdvanceTo(OFFSET + 1e-6)
    depth, status = _out(sys, ctx)
    want = (Z if expected == "frame" else Z_DESIRED) * (1.0 + depth_error)
    np.testing.assert_allclose(depth, want, rtol=1e-12)
    np.testing.assert_array_equal(status, np.zeros(3))
    Z_next = Z + 0.05  # the next frame's own depths: only `true` follows them
    _fix(sys, ctx, uv, Z_next, np.ones(N))
    sim.AdvanceTo(OFFSET + PERIOD + 1e-6)
    want = (Z_next if expected == "frame" else Z_DESIRED) * (1.0 + depth_error)
    np.testing.assert_allclose(_out(sys, ctx)[0], want, rtol=1e-12)


def test_estimated_source_recovers_a_known_pose_and_holds_it_when_too_few_marks_are_seen():
    """Frame 1, three marks in view and no pose yet: Z*. Frame 2, all eight marks of a known
    pose (the frame's own depths are wrong on purpose): the marks' z by hand, status
    (ok, ~0 px, 8). Frame 3, the target moved but only 3 marks seen: frame 2's depths held,
    status (0, 0, 3)."""
    sys, ctx, sim = _system("estimated")
    uv1, Z1 = _view([0.05, 0.1, -0.2], [0.0, 0.01, 0.44])
    few = np.array([1, 1, 1, 0, 0, 0, 0, 0], float)
    _fix(sys, ctx, uv1, 2.0 * Z1, few)
    sim.AdvanceTo(OFFSET + 1e-6)
    depth, status = _out(sys, ctx)
    np.testing.assert_allclose(depth, Z_DESIRED, rtol=1e-12)
    np.testing.assert_array_equal(status, [0.0, 0.0, 3.0])

    _fix(sys, ctx, uv1, 2.0 * Z1, np.ones(N))
    sim.AdvanceTo(OFFSET + PERIOD + 1e-6)
    depth, status = _out(sys, ctx)
    np.testing.assert_allclose(depth, Z1, rtol=1e-7)
    assert status[0] == 1.0 and status[2] == 8.0 and 0.0 <= status[1] < 1e-6

    uv3, Z3 = _view([0.05, 0.1, -0.1], [0.03, 0.0, 0.50])
    assert np.max(np.abs(Z3 - Z1)) > 0.03  # the held depths differ from the new view's
    _fix(sys, ctx, uv3, Z3, few)
    sim.AdvanceTo(OFFSET + 2 * PERIOD + 1e-6)
    depth, status = _out(sys, ctx)
    np.testing.assert_allclose(depth, Z1, rtol=1e-7)
    np.testing.assert_array_equal(status, [0.0, 0.0, 3.0])


def test_a_nonfinite_input_is_named_with_system_port_and_time():
    sys, ctx, sim = _system("true")
    uv, Z = _view([0.0, 0.0, 0.0], [0.0, 0.0, 0.45])
    _fix(sys, ctx, uv, Z, np.ones(N))
    sim.AdvanceTo(OFFSET + 1e-6)
    Z_bad = Z.copy()
    Z_bad[3] = np.nan
    _fix(sys, ctx, uv, Z_bad, np.ones(N))
    with pytest.raises(NonFiniteInputError,
                       match=r"depth_source: input port 'frame_depth'.*t = 0\.0210 s"):
        sim.AdvanceTo(OFFSET + PERIOD + 1e-6)
