"""Each fault has the exact effect it names, at the port where it acts, in the Drake loop and
in the kinematic path (issue 19, item 2). A fault the kinematic path cannot model is refused
there with a named error.

References are independent of the code under test: the marks projected by hand (K and the
camera pose from the logged joint positions), the documented seed draws
(default_rng([seed, frame]) for pixel noise, default_rng([seed, frame, 1]) for dropout), the
scaled intrinsics written out, the effort limits times the scale.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.puma560 import EFFORT_LIMITS
from simulation.build import make_law, resolve_task
from simulation.kinematic_loop import KinematicPathError, rollout
from simulation.scenario import load_scenario
from simulation.simulate import simulate_task

DURATION = 0.3  # s: 15 frames at 50 Hz
FRAMES = 15
SEED = 5


def _setup(overrides, kin):
    s = load_scenario("case_study", [f"duration_s={DURATION}", f"seed={SEED}", *overrides])
    task = resolve_task(s, kin)
    return s, task, make_law(s, task, kin)


def drake(overrides, kin):
    _, task, law = _setup(overrides, kin)
    r = simulate_task(task, law, kinematics=kin)
    assert r.logs["uv"].shape[0] >= FRAMES, r.message
    # Joint positions at the frame times k T (the state is logged at T / 4).
    t = r.logs["state_t"]
    idx = [int(np.argmin(np.abs(t - k * task.period_s))) for k in range(FRAMES)]
    assert np.allclose(t[idx], np.arange(FRAMES) * task.period_s, atol=1e-9)
    q = r.logs["state"][idx, :6]
    return task, law, r, q


def kinematic(overrides, kin):
    _, task, law = _setup(overrides, kin)
    obs = []
    r = rollout(task, law, kin, steps=FRAMES, on_frame=lambda k, o, c: obs.append(o))
    return task, law, r, obs


def exact_view(task, kin, q):
    """The marks' pixels (N, 2) and depths (N,) from posture q, by hand (true camera)."""
    X_WC = kin.X_WC(q)
    p_WM = task.p_TM @ task.X_WT0[:3, :3].T + task.X_WT0[:3, 3]
    p_CM = (p_WM - X_WC[:3, 3]) @ X_WC[:3, :3]
    c = task.camera
    uv = np.column_stack([c.fx * p_CM[:, 0] / p_CM[:, 2] + c.cx,
                          c.fy * p_CM[:, 1] / p_CM[:, 2] + c.cy])
    return uv, p_CM[:, 2]


def _dropped(p: float) -> list[int]:
    return [k for k in range(FRAMES) if np.random.default_rng([SEED, k, 1]).random() < p]


# ----------------------------------------------------------------------------- Drake loop
def test_drake_controller_reads_the_sensing_paths_ports(kin):
    """The logs below are the controller's inputs: its uv and visible come from the camera,
    its depth from the DepthSource, whose frame depth is the projector's (true) one; with
    the frame's own depths unchanged, from the projector directly."""
    from simulation.servo import build_servo_diagram

    _, task, law = _setup([], kin)
    sv = build_servo_diagram(task, law)
    cm = sv.diagram.connection_map()
    c, p = sv.controller, sv.projector
    assert sv.depth_source is None
    with pytest.raises(KeyError):
        sv.logged_port("depth_status")
    assert cm[(c, c.depth_port.get_index())] == (p, p.depth_port.get_index())
    _, task, law = _setup(["faults.depth_error=0.1"], kin)
    sv = build_servo_diagram(task, law)
    cm = sv.diagram.connection_map()
    c, d, p = sv.controller, sv.depth_source, sv.projector

    def source(system, port):
        return cm[(system, port.get_index())]

    assert source(c, c.uv_port) == (p, p.uv_port.get_index())
    assert source(c, c.visible_port) == (p, p.visible_port.get_index())
    assert source(c, c.depth_port) == (d, d.depth_port.get_index())
    assert source(d, d.frame_depth_port) == (p, p.depth_port.get_index())
    assert source(d, d.uv_port) == (p, p.uv_port.get_index())
    logged = sv.logged_port("depth")
    assert logged.size() == 8
    assert (logged.get_system(), logged.get_index()) == (d, d.depth_port.get_index())


@pytest.mark.parametrize("depth", ["true", "measured"])
def test_drake_rendered_camera_depth_comes_from_the_projector_or_the_detector(depth, kin):
    """Rendered camera: uv and visible are the detector's; the depth is the projector's exact
    one (true) or the detector's depth-image reading (measured). The projector is delayed
    and dropped as the detector (same latency, dropout), so its depths travel with the
    detected frame."""
    from simulation.servo import build_servo_diagram

    _, task, law = _setup(["camera.model=rendered", f"sensing.depth={depth}",
                           "faults.depth_error=0.05",
                           "faults.latency_frames=2", "faults.dropout=0.1",
                           "faults.pixel_noise_px=0.3", "faults.image_noise_std=2",
                           "faults.image_blur_px=0.5"], kin)
    sv = build_servo_diagram(task, law)
    cm = sv.diagram.connection_map()
    c, d, p, det = sv.controller, sv.depth_source, sv.projector, sv.detector
    assert cm[(c, c.uv_port.get_index())] == (det, det.uv_port.get_index())
    assert cm[(c, c.depth_port.get_index())] == (d, d.depth_port.get_index())
    want = det if depth == "measured" else p
    assert cm[(d, d.frame_depth_port.get_index())] == (want, want.depth_port.get_index())
    assert (p.faults.latency_frames, p.faults.dropout, p.faults.noise_px) == (2, 0.1, 0.0)
    assert (det.faults.latency_frames, det.faults.dropout, det.faults.noise_px) == (2, 0.1, 0.3)
    assert (det.image_noise_std, det.image_blur_px) == (2.0, 0.5)  # on the image, there


def test_drake_pixel_noise_is_the_seeded_draw_on_the_controllers_uv(kin):
    task, _, r, q = drake(["faults.pixel_noise_px=0.5"], kin)
    for k in range(FRAMES):
        uv, _ = exact_view(task, kin, q[k])
        noise = np.random.default_rng([SEED, k]).normal(0.0, 0.5, (8, 2))
        np.testing.assert_allclose(r.logs["uv"][k].reshape(8, 2), uv + noise, atol=1e-9,
                                   err_msg=f"frame {k}")
        np.testing.assert_allclose(r.logs["depth"][k], exact_view(task, kin, q[k])[1],
                                   rtol=1e-12)


def test_drake_latency_delays_the_controllers_uv_and_depth_by_exactly_k_frames(kin):
    task, _, r, q = drake(["faults.latency_frames=2"], kin)
    for k in range(FRAMES):
        uv, Z = exact_view(task, kin, q[max(k - 2, 0)])
        np.testing.assert_allclose(r.logs["uv"][k].reshape(8, 2), uv, atol=1e-9,
                                   err_msg=f"frame {k}")
        np.testing.assert_allclose(r.logs["depth"][k], Z, rtol=1e-12)
    # Not trivially so: the arm moves between the frames compared.
    assert np.abs(exact_view(task, kin, q[8])[0] - exact_view(task, kin, q[10])[0]).max() > 1.0


def test_drake_dropout_delivers_the_last_frame_taken(kin):
    dropped = _dropped(0.3)
    assert dropped and len(dropped) < FRAMES - 3
    task, _, r, q = drake(["faults.dropout=0.3"], kin)
    src = 0
    for k in range(FRAMES):
        src = src if k in dropped else k
        uv, _ = exact_view(task, kin, q[src])
        np.testing.assert_allclose(r.logs["uv"][k].reshape(8, 2), uv, atol=1e-9,
                                   err_msg=f"frame {k}")


def test_drake_depth_error_scales_the_controllers_depth_and_nothing_else(kin):
    task, _, r, q = drake(["faults.depth_error=0.3"], kin)
    for k in range(FRAMES):
        uv, Z = exact_view(task, kin, q[k])
        np.testing.assert_allclose(r.logs["depth"][k], 1.3 * Z, rtol=1e-12)
        np.testing.assert_allclose(r.logs["depth_true"][k], Z, rtol=1e-12)
        np.testing.assert_allclose(r.logs["uv"][k].reshape(8, 2), uv, atol=1e-9)


def test_drake_intrinsics_error_is_the_controllers_belief_not_the_pixels(kin):
    err = [0.05, -0.03, 0.02, 0.01]
    task, law, r, q = drake([f"faults.intrinsics_error={err}", "sensing.depth=estimated"], kin)
    c = law.camera
    assert (c.fx, c.fy, c.cx, c.cy) == pytest.approx((840.0, 776.0, 326.4, 242.4), rel=1e-15)
    assert r.servo.depth_source.config.camera == c  # the depth estimate believes the same
    for k in range(FRAMES):
        uv, Z = exact_view(task, kin, q[k])  # the true camera's pixels
        np.testing.assert_allclose(r.logs["uv"][k].reshape(8, 2), uv, atol=1e-9)
    # The estimated depths see the error: a 5 % longer focal length reads as a farther target.
    rel = r.logs["depth"][:FRAMES] / r.logs["depth_true"][:FRAMES] - 1.0
    assert 0.005 < np.median(rel) < 0.06


def test_drake_torque_limit_scale_clips_the_plants_torque_at_the_scaled_limits(kin):
    task, _, r, _ = drake(["faults.torque_limit_scale=0.15"], kin)
    limit = 0.15 * EFFORT_LIMITS
    np.testing.assert_array_equal(r.logs["torque"],
                                  np.clip(r.logs["torque_requested"], -limit, limit))
    assert np.any(np.isclose(np.abs(r.logs["torque"]), limit[None], rtol=0, atol=1e-12))
    assert np.any(np.abs(r.logs["torque_requested"]) > limit[None] + 1.0)


def test_drake_depth_sources_desired_and_estimated(kin):
    task, _, r, q = drake(["sensing.depth=desired"], kin)
    np.testing.assert_array_equal(r.logs["depth"],
                                  np.tile(task.Z_desired, (len(r.logs["depth"]), 1)))
    task, _, r, q = drake(["sensing.depth=estimated"], kin)
    for k in range(FRAMES):
        np.testing.assert_allclose(r.logs["depth"][k], exact_view(task, kin, q[k])[1],
                                   rtol=1e-8)
    assert np.all(r.logs["depth_status"][:FRAMES, 0] == 1.0)
    assert np.all(r.logs["depth_status"][:FRAMES, 2] == 8)


# ----------------------------------------------------------------------------- kinematic
def test_kinematic_noise_latency_dropout_and_depth_error_as_in_the_drake_loop(kin):
    task, _, r, obs = kinematic(["faults.pixel_noise_px=0.5"], kin)
    for k in range(FRAMES):
        uv, Z = exact_view(task, kin, r.q[k])
        noise = np.random.default_rng([SEED, k]).normal(0.0, 0.5, (8, 2))
        np.testing.assert_allclose(obs[k].uv, uv + noise, atol=1e-9)
    task, _, r, obs = kinematic(["faults.latency_frames=3", "faults.depth_error=-0.2"], kin)
    for k in range(FRAMES):
        uv, Z = exact_view(task, kin, r.q[max(k - 3, 0)])
        np.testing.assert_allclose(obs[k].uv, uv, atol=1e-9)
        np.testing.assert_allclose(obs[k].Z, 0.8 * Z, rtol=1e-12)
    dropped = _dropped(0.3)
    task, _, r, obs = kinematic(["faults.dropout=0.3"], kin)
    src = 0
    for k in range(FRAMES):
        src = src if k in dropped else k
        np.testing.assert_allclose(obs[k].uv, exact_view(task, kin, r.q[src])[0], atol=1e-9)


def test_kinematic_depth_sources_and_intrinsics(kin):
    task, law, r, obs = kinematic(["sensing.depth=desired",
                                   "faults.intrinsics_error=[0.05, 0, 0, 0]"], kin)
    assert law.camera.fx == pytest.approx(840.0, rel=1e-15) and law.camera.fy == 800.0
    for k in range(FRAMES):
        np.testing.assert_array_equal(obs[k].Z, task.Z_desired)
        np.testing.assert_allclose(obs[k].uv, exact_view(task, kin, r.q[k])[0], atol=1e-9)
    task, _, r, obs = kinematic(["sensing.depth=estimated"], kin)
    for k in range(FRAMES):
        np.testing.assert_allclose(obs[k].Z, exact_view(task, kin, r.q[k])[1], rtol=1e-8)


@pytest.mark.parametrize("overrides, named", [
    (["faults.torque_limit_scale=0.5"], "faults.torque_limit_scale"),
    (["camera.model=rendered"], "camera.model=rendered"),
    (["camera.model=rendered", "faults.image_noise_std=2"], "faults.image_noise_std"),
    (["camera.model=rendered", "faults.image_blur_px=1"], "faults.image_blur_px"),
    (["camera.model=rendered", "faults.image_lighting_change=0.3"],
     "faults.image_lighting_change"),
    (["camera.model=rendered", "sensing.depth=measured"], "camera.model=rendered"),
])
def test_kinematic_path_refuses_what_it_cannot_model_by_name(overrides, named, kin):
    _, task, law = _setup(overrides, kin)
    with pytest.raises(KinematicPathError, match=named.replace(".", r"\.")):
        rollout(task, law, kin, steps=2)
