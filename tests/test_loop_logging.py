"""The Drake loop's leaner bookkeeping (issue 25) records what it recorded before.

- `LogBundle` (one Multiplexer + one logger per period) against one Drake LogVectorOutput per
  signal, the reference, on the same diagram;
- the pose-error log of a loop without CameraPoseError (a law that does not read it) against
  the log of the same loop with the system in it;
- which laws declare that they read the ground-truth pose error;
- the rendered camera's detection without image faults (the RGBA and float32 depth read as
  rendered, no copies) against detection on the faults' output image and a float64 depth.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Sine
from test_mark_detection import CAM, COLORS, R, grid_spheres, ray_cast

from controllers.base import needs_pose_error
from simulation.build import make_law, resolve_task
from simulation.log_bundle import LogBundle
from simulation.scenario import load_scenario
from simulation.servo import build_servo_diagram
from simulation.simulate import collect_logs


def test_a_log_bundle_records_what_one_logger_per_signal_records():
    builder = DiagramBuilder()
    a = builder.AddSystem(Sine(np.array([1.0, 2.0]), np.array([3.0, 5.0]), np.zeros(2)))
    b = builder.AddSystem(Sine(np.array([0.5, 1.5, 2.5]), np.array([7.0, 1.0, 2.0]),
                               np.array([0.1, 0.2, 0.3])))
    bundle = LogBundle("test", 0.01)
    bundle.add("a", a.get_output_port(0))
    bundle.add("b", b.get_output_port(0), every=3)
    bundle.build(builder)
    ref_a = LogVectorOutput(a.get_output_port(0), builder, 0.01)
    ref_b = LogVectorOutput(b.get_output_port(0), builder, 0.03)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.5)
    ctx = sim.get_context()
    got = bundle.read(ctx)
    for name, ref in (("a", ref_a), ("b", ref_b)):
        log = ref.FindLog(ctx)
        t, data = got[name]
        np.testing.assert_allclose(t, log.sample_times(), rtol=0, atol=1e-12)
        # (the two loggers' sample times may differ by an ulp: 3 k 0.01 against k 0.03)
        np.testing.assert_allclose(data, np.asarray(log.data()).T, rtol=0, atol=1e-12)
    assert got["a"][1].shape == (51, 2) and got["b"][1].shape == (17, 3)


def test_a_log_bundle_rejects_a_signal_twice_and_a_bad_decimation():
    builder = DiagramBuilder()
    a = builder.AddSystem(Sine(np.ones(1), np.ones(1), np.zeros(1)))
    bundle = LogBundle("test", 0.01)
    bundle.add("a", a.get_output_port(0))
    with pytest.raises(ValueError, match="'a' added twice"):
        bundle.add("a", a.get_output_port(0))
    with pytest.raises(ValueError, match="every must be >= 1"):
        bundle.add("b", a.get_output_port(0), every=0)


def _logs(task, law, duration, pose_error):
    servo = build_servo_diagram(task, law, pose_error=pose_error)
    sim = Simulator(servo.diagram)
    servo.set_initial_conditions(sim.get_mutable_context(), task.q0)
    sim.AdvanceTo(duration)
    return servo, collect_logs(servo, sim.get_context())


@pytest.mark.parametrize("overrides", [[], ["target.motion=circular"]])
def test_the_pose_error_log_without_the_system_is_the_systems(kin, overrides):
    """IBVS does not read the pose error: its loop has no CameraPoseError, and the log computed
    from the logged states equals the one the system logs in the same loop."""
    s = load_scenario("case_study", ["duration_s=1.2", *overrides])
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    without, a = _logs(task, law, 1.2, None)
    with_system, b = _logs(task, make_law(s, task, kin), 1.2, True)
    assert without.pose_error is None and with_system.pose_error is not None
    assert "camera_pose_error" not in {x.get_name() for x in without.diagram.GetSystems()}
    np.testing.assert_array_equal(a["pose_error_t"], b["pose_error_t"])
    np.testing.assert_allclose(a["pose_error"], b["pose_error"], rtol=0, atol=1e-12)
    assert np.abs(b["pose_error"]).max() > 0.01  # the errors are not trivially zero
    np.testing.assert_array_equal(a["state"], b["state"])  # the system changed nothing


@pytest.mark.parametrize(("scenario", "overrides", "reads"), [
    ("case_study", [], False), ("rives", [], False),
    ("rives", ["controller.rives.variant=egt"], True),
    ("case_study", ["controller.name=pbvs", "controller.pbvs.pose=ground_truth"], True),
    ("case_study", ["controller.name=pbvs", "controller.pbvs.pose=estimated"], False),
    ("case_study", ["controller.name=ibvs2half"], False),
    ("case_study", ["controller.name=partitioned"], False),
    ("ann", [], False), ("ann_ibvs", [], False), ("ann_chapter", [], False),
    ("ann_partitioned", [], False),
])
def test_each_law_declares_whether_it_reads_the_pose_error(kin, scenario, overrides, reads):
    s = load_scenario(scenario, overrides)
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    assert needs_pose_error(law) is reads
    servo = build_servo_diagram(task, law)
    assert (servo.pose_error is not None) is reads


def test_an_undeclared_law_gets_the_pose_error():
    class Law:  # declares nothing
        pass

    assert needs_pose_error(Law()) is True


def test_detection_without_image_faults_reads_the_rendered_images_as_they_are():
    from diagrams.mark_detector import detect_frame
    from vision.mark_detection import DetectorParams, apply_image_faults, detect_marks

    rgb, depth = ray_cast(grid_spheres(), COLORS)
    rgba = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    params = DetectorParams(mark_radius_m=R)
    img, uv, Z, vis = detect_frame(rgba, depth, CAM, 8, params)
    ref = detect_marks(apply_image_faults(rgba), depth.astype(np.float64), CAM, params, 8)
    assert vis.all() and ref.visible.all()
    np.testing.assert_array_equal(img, rgb)
    np.testing.assert_array_equal(uv, ref.uv)
    np.testing.assert_array_equal(Z, ref.depth)
