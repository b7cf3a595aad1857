"""The sensing path's pure functions (vision/frame_pipeline.py, vision/depth_source.py) and
the scenario keys that configure them, against hand-built frames, documented seed draws
and known poses."""

from __future__ import annotations

import numpy as np
import pytest
from references import random_target_pose

from models.target import target_marks
from simulation.scenario import ScenarioError, load_scenario
from vision import PinholeCamera
from vision.depth_source import DepthSourceConfig, initial_pose_memory, sense_depth
from vision.frame_pipeline import (
    FrameFaults,
    advance_frames,
    apply_pixel_noise,
    frame_dropped,
    initial_frames,
    split_frame,
)

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
N = 3


def _capture_of(k: int):
    """A distinct hand-made raw frame per index: uv = (100 + k, 200 + i), Z = 1 + k / 10."""
    uv = np.array([[100.0 + k, 200.0 + i] for i in range(N)])
    return lambda: (uv, np.full(N, 1.0 + 0.1 * k), np.ones(N, bool))


def _run(faults: FrameFaults, frames: int) -> list[np.ndarray]:
    """Delivered frames 0..frames-1, the projector's sequence: initialization with frame 0,
    then one advance per frame index from 0."""
    buffer, _ = initial_frames(_capture_of(0), CAM, faults)
    out = []
    for k in range(frames):
        buffer, delivered = advance_frames(buffer, k, _capture_of(k), CAM, faults)
        out.append(delivered)
    return out


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_latency_delivers_frame_k_minus_latency(latency):
    out = _run(FrameFaults(latency_frames=latency), 8)
    for k, frame in enumerate(out):
        uv, Z, vis = split_frame(frame, N)
        src = max(k - latency, 0)  # before the pipeline fills, frame 0 (it filled the buffer)
        np.testing.assert_array_equal(uv[:, 0], 100.0 + src)
        np.testing.assert_array_equal(Z, 1.0 + 0.1 * src)
        assert vis.all()


def test_dropout_holds_the_last_frame_taken_and_latency_still_moves_on():
    f = FrameFaults(latency_frames=1, dropout=0.5, seed=3)
    dropped = [k for k in range(12) if np.random.default_rng([3, k, 1]).random() < 0.5]
    assert 2 <= len(dropped) <= 10  # the premise: this seed drops some, not all
    assert [k for k in range(12) if frame_dropped(0.5, 3, k)] == dropped
    taken = {}
    last = 0  # frame 0 from the initialization
    for k in range(12):
        last = last if k in dropped else k
        taken[k] = last
    out = _run(f, 12)
    for k in range(12):
        src = taken[max(k - 1, 0)] if k >= 1 else 0
        assert split_frame(out[k], N)[0][0, 0] == 100.0 + src, k


def test_pixel_noise_is_the_documented_draw_on_visible_marks_and_hides_marks_pushed_out():
    # Marks 1 px inside each border (u = 1, 639, v = 1, 479) and one in the middle; the last
    # is hidden. With 2 px noise some border marks leave the image.
    uv = np.array([[1.0, 100.0], [639.0, 100.0], [300.0, 1.0], [300.0, 479.0],
                   [320.0, 240.0], [-50.0, 10.0]] * 3)
    vis = np.ones(len(uv), bool)
    vis[5::6] = False
    noisy, v = apply_pixel_noise(uv, vis, CAM, 2.0, 7, 4)
    d = np.random.default_rng([7, 4]).normal(0.0, 2.0, uv.shape)
    moved = uv + d
    inside = ((moved[:, 0] >= 0) & (moved[:, 0] < 640) & (moved[:, 1] >= 0)
              & (moved[:, 1] < 480))
    np.testing.assert_array_equal(v, vis & inside)
    assert 0 < np.count_nonzero(vis & ~inside) < np.count_nonzero(vis)  # the premise
    np.testing.assert_allclose(noisy[v], moved[v], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(noisy[~v], uv[~v])  # hidden: untouched
    # Zero noise returns the inputs themselves.
    same, v0 = apply_pixel_noise(uv, vis, CAM, 0.0, 7, 4)
    assert same is uv and v0 is vis


def _pose(seed: int) -> np.ndarray:
    return random_target_pose(seed, 0.4, 0.03, (0.35, 0.6))


P_TM = target_marks(np.array([0.14, 0.10, 0.08]))


def _view(X):
    p_C = P_TM @ X[:3, :3].T + X[:3, 3]
    return CAM.to_pixels(p_C[:, :2] / p_C[:, 2:]), p_C[:, 2]


def test_depth_sources_and_the_depth_fault():
    X = _pose(0)
    uv, Z = _view(X)
    Z_d = np.linspace(0.4, 0.5, 8)
    vis = np.ones(8, bool)
    mem = initial_pose_memory()
    for src, want in (("true", Z), ("desired", Z_d)):
        for err in (0.0, 0.3, -0.2):
            cfg = DepthSourceConfig(src, err, Z_d)
            out, _, status = sense_depth(cfg, uv, Z, vis, mem)
            np.testing.assert_allclose(out, (1.0 + err) * want, rtol=1e-15)
            np.testing.assert_array_equal(status, 0.0)
    cfg = DepthSourceConfig("estimated", 0.3, Z_d, P_TM, CAM)
    out, mem2, status = sense_depth(cfg, uv, np.zeros(8), vis, mem)  # never reads Z_frame
    np.testing.assert_allclose(out, 1.3 * Z, rtol=1e-9)
    assert status[0] == 1.0 and status[2] == 8 and status[1] < 1e-6
    np.testing.assert_allclose(mem2[:16].reshape(4, 4), X, atol=1e-9)
    assert mem2[16] == 1.0


def test_estimated_depth_fallbacks_desired_first_then_the_last_good_pose():
    cfg = DepthSourceConfig("estimated", 0.0, np.full(8, 0.45), P_TM, CAM)
    uv, Z = _view(_pose(1))
    three = np.zeros(8, bool)
    three[:3] = True
    out, mem, status = sense_depth(cfg, uv, Z, three, initial_pose_memory())
    np.testing.assert_array_equal(out, 0.45)  # no pose yet: the desired depths
    assert status[0] == 0.0 and mem[16] == 0.0
    _, mem, _ = sense_depth(cfg, uv, Z, np.ones(8, bool), mem)  # a good frame
    uv2, Z2 = _view(_pose(2))
    out, mem3, status = sense_depth(cfg, uv2, Z2, three, mem)  # lost again: held pose
    np.testing.assert_allclose(out, Z, rtol=1e-9)
    assert status[0] == 0.0
    np.testing.assert_array_equal(mem3, mem)


def test_estimated_depth_recovers_from_a_far_warm_start_through_the_dlt():
    cfg = DepthSourceConfig("estimated", 0.0, np.full(8, 0.45), P_TM, CAM)
    uv, Z = _view(_pose(3))
    far = np.eye(4)  # the target behind the camera: no refinement from there gets it back
    far[:3, 3] = [0.0, 0.0, -0.5]
    mem = np.concatenate([far.reshape(16), [1.0]])
    out, _, status = sense_depth(cfg, uv, Z, np.ones(8, bool), mem)
    assert status[0] == 1.0
    np.testing.assert_allclose(out, Z, rtol=1e-8)


def test_depth_source_config_refuses_unknown_and_unfit_models():
    with pytest.raises(ValueError, match="depth source 'sonar'"):
        DepthSourceConfig("sonar")
    with pytest.raises(ValueError, match="needs the mark model"):
        DepthSourceConfig("estimated")
    flat = P_TM.copy()
    flat[:, 2] = 0.0
    with pytest.raises(ValueError, match="coplanar"):
        DepthSourceConfig("estimated", p_TM=flat, camera=CAM)


@pytest.mark.parametrize("overrides, key, text", [
    (["sensing.depth=sonar"], "sensing.depth", "must be one of"),
    (["sensing.depth=measured"], "sensing.depth", "needs camera.model: rendered"),
    (["sensing.depth=estimated", "target.size_m=[0.14, 0.10, 1e-9]"], "target.size_m",
     "cannot give a pose"),
    (["sensing.pose_max_rms_px=0"], "sensing.pose_max_rms_px", "must be in (0, 100]"),
    (["controller.ibvs.depth_policy=desired", "faults.depth_error=0.2"], "faults.depth_error",
     "has no effect"),
    (["controller.ibvs.depth_policy=desired", "sensing.depth=estimated"], "sensing.depth",
     "has no effect"),
])
def test_sensing_keys_are_checked_at_load_naming_the_key(overrides, key, text):
    with pytest.raises(ScenarioError) as e:
        load_scenario("case_study", overrides)
    assert e.value.key == key and text in str(e.value)


def test_sensing_defaults_to_the_true_depths():
    s = load_scenario("case_study")
    assert s.sensing.depth == "true"
    for src in ("true", "desired", "estimated"):
        assert load_scenario("case_study", [f"sensing.depth={src}"]).sensing.depth == src
    assert load_scenario("case_study", ["camera.model=rendered", "sensing.depth=measured"]
                         ).sensing.depth == "measured"


def test_observe_without_the_rollouts_state_refuses_latency_and_dropout(kin):
    from simulation.build import resolve_task
    from simulation.task import observe

    for key in ("faults.latency_frames=1", "faults.dropout=0.2"):
        task = resolve_task(load_scenario("case_study", [key]), kin)
        with pytest.raises(ValueError, match="need the frames before this one"):
            observe(task, kin, task.q0, 3)
    task = resolve_task(load_scenario("case_study", ["faults.depth_error=0.5"]), kin)
    obs = observe(task, kin, task.q0, 0)  # memoryless: fine, and the fault acts
    from vision.marks import observe_marks

    _, Z, _ = observe_marks(task.camera, kin.X_WC(task.q0), task.X_WT0, task.p_TM)
    np.testing.assert_allclose(obs.Z, 1.5 * Z, rtol=1e-12)


@pytest.mark.parametrize("overrides, text", [
    (["sensing.depth=sonar"], "'sensing.depth' must be one of"),
    (["sensing.depth=measured"], "measured needs camera.model: rendered"),
    (["sensing.depth=estimated", "target.size_m=[0.14, 0.10, 1e-9]"],
     "'target.size_m' cannot give a pose"),
])
def test_run_py_refuses_bad_sensing_with_exit_2_and_no_traceback(overrides, text, capsys,
                                                                tmp_path):
    import run

    args = ["--no-meshcat", "--out", str(tmp_path)]
    for o in overrides:
        args += ["--set", o]
    assert run.main(args) == 2
    err = capsys.readouterr().err
    assert text in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # refused before anything ran


# ------------------------------------------------------- estimated depth, miscalibrated camera
def _believed_K(s, task):
    from simulation.build import controller_camera

    return controller_camera(s, task).K


def test_estimated_depth_serves_a_camera_with_focal_errors_of_opposite_signs(kin):
    """fx 5 % long and fy 5 % short: no rigid pose explains the image (RMS ~7 px on the case
    study's view), yet the pose is estimated (the default gate, 20 px, is PBVS's) and its
    depths are OpenCV's solvePnP depths with the same intrinsics."""
    import cv2

    from simulation.build import resolve_task
    from simulation.task import sense, start_sensing

    s = load_scenario("case_study", ["sensing.depth=estimated",
                                     "faults.intrinsics_error=[0.05, -0.05, 0.05, -0.05]"])
    task = resolve_task(s, kin)
    state = start_sensing(task, kin, task.q0)
    uv, Z, vis = sense(task, kin, task.q0, 0, state)
    ok, rms, n_used = state.depth_status
    assert ok == 1.0 and n_used == 8 and 5.0 < rms < 20.0
    _, rvec, tvec = cv2.solvePnP(task.p_TM, uv, _believed_K(s, task), None,
                                 flags=cv2.SOLVEPNP_ITERATIVE)
    R = cv2.Rodrigues(rvec)[0]
    np.testing.assert_allclose(Z, task.p_TM @ R[2] + tvec[2, 0], rtol=1e-5)


def test_ibvs2half_with_estimated_depth_rests_at_the_goal_under_an_intrinsics_error(kin):
    """Its error term log(Z / Z*) compares the estimated depth with Z* estimated the same way
    from the desired image (OpenCV's solvePnP depths with the believed intrinsics), so at the
    desired posture the command is zero although both depths are ~5 % off the truth."""
    import cv2

    from simulation.build import make_law, resolve_task
    from simulation.task import observe, start_sensing

    s = load_scenario("case_study", ["controller.name=ibvs2half", "sensing.depth=estimated",
                                     "faults.intrinsics_error=[0.05, 0.05, 0.05, 0.05]"])
    task = resolve_task(s, kin)
    law = make_law(s, task, kin)
    _, rvec, tvec = cv2.solvePnP(task.p_TM, task.uv_desired, _believed_K(s, task), None,
                                 flags=cv2.SOLVEPNP_ITERATIVE)
    Z_star = task.p_TM @ cv2.Rodrigues(rvec)[0][2] + tvec[2, 0]
    np.testing.assert_allclose(law.Z_desired, Z_star, rtol=1e-6)
    assert np.all(np.abs(law.Z_desired / task.Z_desired - 1.0) > 0.01)  # not the true Z*
    q = task.q_desired
    obs = observe(task, kin, q, 0, sensing=start_sensing(task, kin, q))
    qdot = law.command(obs, law.initial_memory()).qdot
    assert np.abs(qdot).max() < 1e-6
