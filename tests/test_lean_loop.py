"""The Drake loop without the systems it does not need (issue 25 item 4, fifth round) logs
what the loop with them logs, bit for bit:

- RIVES's phase 3 (and the RIVES-taught network's) estimates no F in the loop; the F and
  status logs come from the logged frames after the run and the law fills in its phase-3
  record of F there. Reference: the same loop with the law reading F on every frame (what
  the loop did before), on several scenarios and seeds;
- a static target is anchored geometry, no TargetPose and no trajectory source. Reference:
  the same target as a "linear" motion at zero velocity, which keeps both systems;
- the frame's signals share the plant-step logger. Reference: a camera-rate logger of
  their own.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Role

import diagrams.epipolar_estimator as estimator_module
import simulation.servo as servo_module
from controllers.base import DIAG_INDEX
from controllers.rives import MEMORY, RivesLaw
from simulation.build import make_law, resolve_task
from simulation.scenario import load_scenario
from simulation.servo import build_servo_diagram, frame_sample_stride
from simulation.simulate import simulate_task

PENCIL = MEMORY.index("pencil_frames")


def _run(kin, scenario: str, overrides: list[str]):
    s = load_scenario(scenario, overrides)
    task = resolve_task(s, kin)
    return simulate_task(task, make_law(s, task, kin), kinematics=kin)


def _assert_same_logs(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("scenario, overrides", [
    ("rives", []),
    ("rives", ["faults.pixel_noise_px=0.5", "seed=3"]),
    ("rives", ["faults.pixel_noise_px=1.0", "seed=5", "duration_s=3.0"]),
    ("ann", ["duration_s=3.0"]),
])
def test_phase_3_without_f_logs_what_reading_f_every_frame_logs(kin, monkeypatch, scenario,
                                                                  overrides):
    estimates = []
    kernel = estimator_module.estimate_epipolar_unchecked

    def counted(*args):
        estimates.append(1)
        return kernel(*args)

    monkeypatch.setattr(estimator_module, "estimate_epipolar_unchecked", counted)
    lean = _run(kin, scenario, overrides)
    in_loop = len(estimates)
    memory = lean.logs["memory"]
    phase_before = np.r_[1.0, memory[:-1, 0]]  # the phase each frame's command started in
    # F was estimated in the loop exactly for the frames whose command read it: the first,
    # and those that started in phase 1 or 2.
    assert in_loop == 1 + int(np.sum(phase_before[1:] < 2.5))
    assert np.sum(phase_before > 2.5) > 50  # most of the run is phase 3
    estimates.clear()
    monkeypatch.setattr(RivesLaw, "reads_fundamental", lambda self, memory: True)
    full = _run(kin, scenario, overrides)
    assert len(estimates) > in_loop + 50  # (the reference did estimate F in phase 3)
    _assert_same_logs(lean.logs, full.logs)
    assert lean.metrics == {**full.metrics, "wall_time_s": lean.metrics["wall_time_s"],
                            "real_time_factor": lean.metrics["real_time_factor"]}


def test_the_phase_3_record_counts_pencil_frames_as_the_loop_did(kin, monkeypatch):
    """Near the goal the estimate degenerates and RIVES's own pencil estimate takes over
    (pencil_frames counts them, running; epipolar_valid is the pencil's), while the network
    reports the estimate's own validity: the filled-in records are the loop's."""
    lean = {n: _run(kin, n, []) for n in ("rives", "ann")}
    monkeypatch.setattr(RivesLaw, "reads_fundamental", lambda self, memory: True)
    full = {n: _run(kin, n, []) for n in ("rives", "ann")}
    for name in ("rives", "ann"):
        memory, diag = full[name].logs["memory"], full[name].logs["diagnostics"]
        phase3 = memory[:, 0] > 2.5
        assert np.sum(np.diff(memory[:, PENCIL])[phase3[1:]]) >= 5  # pencil frames in phase 3
        np.testing.assert_array_equal(lean[name].logs["memory"], memory)
        np.testing.assert_array_equal(lean[name].logs["diagnostics"], diag)
        rescued = diag[:, DIAG_INDEX["epipolar_valid"]] != full[name].logs["epipolar_status"][:, 0]
        assert np.sum(rescued) >= 5 if name == "rives" else not np.any(rescued)


def test_a_deferred_frame_outside_phase_3_is_refused(kin):
    s = load_scenario("rives")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    from controllers.base import Observation

    obs = Observation(uv=task.uv_desired + 5.0, uv_desired=task.uv_desired,
                      Z=np.full(task.num_points, 0.5), visible=np.ones(task.num_points, bool),
                      q=task.q0, epipolar_deferred=True)
    with pytest.raises(ValueError, match="F deferred in phase 1"):
        law.command(obs, law.initial_memory())
    assert law.reads_fundamental(law.initial_memory())


def test_a_static_target_logs_what_a_target_moving_at_zero_speed_logs(kin):
    static = _run(kin, "case_study", ["duration_s=2.0"])
    moving = _run(kin, "case_study", ["duration_s=2.0", "target.motion=linear",
                                      "target.velocity_mps=[0.0, 0.0, 0.0]"])
    _assert_same_logs(static.logs, moving.logs)
    assert static.servo.target_pose_constant is not None
    assert moving.servo.target_pose_constant is None


def test_a_static_target_is_anchored_geometry_where_target_pose_puts_it(case_study, case_task,
                                                                        kin):
    servo = build_servo_diagram(case_task, make_law(case_study, case_task, kin))
    sg = next(x for x in servo.diagram.GetSystems() if x.get_name() == "scene_graph")
    inspector = sg.model_inspector()
    X_WT = servo.target.X_WT
    by_name = {inspector.GetName(g): g for g in inspector.GetAllGeometryIds(Role.kIllustration)}
    for i, p_TM in enumerate(case_task.p_TM):
        g = by_name[f"target::mark{i}"]
        assert inspector.GetFrameId(g) == inspector.world_frame_id()  # anchored
        X_WG = inspector.GetPoseInFrame(g).GetAsMatrix4()
        np.testing.assert_allclose(X_WG[:3, 3], X_WT[:3, :3] @ p_TM + X_WT[:3, 3], atol=1e-12)
    np.testing.assert_allclose(inspector.GetPoseInFrame(by_name["target::body"])
                               .GetAsMatrix4(), X_WT, atol=1e-12)
    np.testing.assert_allclose(X_WT, case_task.X_WT0, atol=1e-12)


def test_the_frame_signals_in_the_plant_step_logger_log_what_a_camera_rate_logger_logs(
        kin, monkeypatch):
    shared = _run(kin, "rives", ["duration_s=1.0"])
    assert [b.name for b in shared.servo.log_bundles] == ["plant_step"]
    monkeypatch.setattr(servo_module, "frame_sample_stride", lambda *args: None)
    own = _run(kin, "rives", ["duration_s=1.0"])
    assert [b.name for b in own.servo.log_bundles] == ["plant_step", "frame"]
    _assert_same_logs(shared.logs, own.logs)


def test_frame_sample_stride_only_where_every_frame_time_is_a_plant_sample_time():
    assert frame_sample_stride(0.02, 0.001, 5.0) == 20
    assert frame_sample_stride(0.01, 0.001, 60.0) == 10
    assert frame_sample_stride(0.01, 0.001, 61.0) is None  # (a long run: memory)
    # 3 x 0.05 = 0.15000000000000002 but 150 x 0.001 = 0.15: not the same instant
    assert 3 * 0.05 != 150 * 0.001
    assert frame_sample_stride(0.05, 0.001, 5.0) is None
    assert frame_sample_stride(0.05, 0.001, 0.05) == 50  # (frames 0-2 only: 0.15 is the 4th)
    # a 0.1 s run: frames 0-2 and the one beyond, k = 3 at 0.15 s: not the same instant
    assert frame_sample_stride(0.05, 0.001, 0.1) is None
    assert frame_sample_stride(1 / 30, 0.001, 5.0) is None  # not a whole number of steps


@pytest.mark.parametrize("defer", [False, True])
def test_the_controller_skips_f_only_when_deferring_and_the_law_does_not_read_it(kin, defer):
    """In phase 3 a controller built with defer_fundamental does not read its F inputs (a
    NaN there is never seen) and the law sees epipolar_deferred; one built without reads
    them, as any standalone controller does (the NaN is refused, naming the port)."""
    from pydrake.systems.analysis import Simulator

    from diagrams.ports import NonFiniteInputError
    from diagrams.servo_controller import VisualServoController

    s = load_scenario("rives")
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    ctl = VisualServoController(law, task.num_points, defer_fundamental=defer)
    ctx = ctl.CreateDefaultContext()
    uv_d = task.uv_desired.reshape(-1)
    for name, v in {"uv": uv_d + 2.0, "uv_desired": uv_d, "depth": task.Z_desired,
                    "visible": np.ones(8), "robot_state": np.r_[task.q0, np.zeros(6)],
                    "fundamental": np.full(9, np.nan), "epipolar_status": np.zeros(4)}.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    memory = law.initial_memory()
    memory[0] = 3.0  # phase 3
    ctl.set_memory(ctx, memory)
    sim = Simulator(ctl, ctx)
    if not defer:
        with pytest.raises(NonFiniteInputError, match="input port 'fundamental'"):
            sim.AdvanceTo(0.03)
        return
    ctx.SetTime(0.001)  # the first frame reads F, whatever the phase
    with pytest.raises(NonFiniteInputError, match="input port 'fundamental'"):
        ctl.observation(ctx, memory)
    ctx.SetTime(0.021)
    obs = ctl.observation(ctx, memory)
    assert obs.epipolar_deferred and not obs.epipolar_valid and not obs.F.any()
    memory[0] = 2.0
    with pytest.raises(NonFiniteInputError, match="input port 'fundamental'"):
        ctl.observation(ctx, memory)  # phase 2 reads F


def test_constant_desired_features_are_checked_and_read_only(kin):
    from diagrams.epipolar_estimator import EpipolarEstimator
    from diagrams.servo_controller import VisualServoController

    s = load_scenario("rives")
    task = resolve_task(s, kin)
    bad = task.uv_desired.copy()
    bad[3, 1] = np.nan
    est = EpipolarEstimator(task.num_points, uv_desired=task.uv_desired)
    np.testing.assert_array_equal(est.uv_desired, task.uv_desired.reshape(-1, 2))
    assert not est.uv_desired.flags.writeable
    with pytest.raises(ValueError, match="uv_desired must be finite"):
        EpipolarEstimator(task.num_points, uv_desired=bad)
    with pytest.raises(ValueError, match="rives_controller: uv_desired must be finite"):
        VisualServoController(make_law(s, task, kin), task.num_points, uv_desired=bad)
