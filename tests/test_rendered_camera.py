"""The rendered camera: Drake's VTK RgbdSensor + the MarkDetector, against the projection."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.feature_projector import CameraFeatureProjector
from diagrams.mark_detector import MarkDetector
from experiments.report_camera import write_camera_figures
from models.kinematics import PumaKinematics
from models.target import target_marks
from simulation.build import make_law, resolve_task
from simulation.render_camera import MARK_RADIUS_M, StaticRenderer, core_size
from simulation.scenario import ScenarioError, load_scenario
from simulation.simulate import simulate_task
from vision.camera import PinholeCamera
from vision.mark_detection import Reason, detect_marks
from vision.marks import observe_marks
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
SIZE = np.array([0.14, 0.10, 0.08])
P_TM = target_marks(SIZE)


@pytest.fixture(scope="module")
def renderer() -> StaticRenderer:
    return StaticRenderer(CAM, P_TM, SIZE)


def test_drake_pixel_convention_matches_pinhole_camera():
    # A red mark on the optical axis and an orange one off it, nothing else in view: the
    # rendered blobs' area centroids (pixel j covers [j, j+1)) are the projections, so
    # Drake's CameraInfo(cx, cy) and PinholeCamera's (cx, cy) mean the same thing.
    p = np.array([[0.0, 0.0, 0.0], [0.06, 0.04, 0.0]] + [[0.0, 0.0, -1.0]] * 6)
    r = StaticRenderer(CAM, p, np.full(3, 1e-3))
    rgba, _ = r.render(make_pose(np.eye(3), [0.0, 0.0, 0.40]))
    uv, _ = CAM.project(p[:2] + [0.0, 0.0, 0.40])
    red, green, blue = (rgba[..., i].astype(int) for i in range(3))
    masks = [(red > 40) & (green < 20) & (blue < 20), (red > 40) & (green > 30) & (blue < 20)]
    for mask, expected in zip(masks, uv, strict=True):
        rows, cols = np.nonzero(mask)
        np.testing.assert_allclose([cols.mean() + 0.5, rows.mean() + 0.5], expected, atol=0.15)


def test_render_and_detect_match_the_projection_on_known_poses(renderer):
    errors, dz = [], []
    for rpy_deg, xyz in (((0, 0, 0), (0.0, 0.0, 0.45)), ((15, -10, 30), (0.03, -0.02, 0.40)),
                         ((-12, 20, -60), (-0.05, 0.04, 0.55))):
        X_CT = make_pose(rotation_from_rpy(np.deg2rad(rpy_deg)), np.array(xyz))
        rgba, depth = renderer.render(X_CT)
        det = detect_marks(rgba, depth, CAM)
        uv, Z, vis = observe_marks(CAM, np.eye(4), X_CT, P_TM)
        assert vis.all()
        assert det.visible.sum() >= 7, det.reason
        e = np.linalg.norm(det.uv - uv, axis=1)[det.visible]
        errors.append(e)
        dz.append((det.depth - Z)[det.visible])
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e**2)) < 0.1 and e.max() < 0.3
    assert np.abs(np.concatenate(dz)).max() < 2e-4


def _ray_blocked_by_core(p_TM: np.ndarray, i: int, X_CT: np.ndarray) -> bool:
    """Does the ray from the camera centre to mark i cross the core block first? (slabs)"""
    half = 0.5 * core_size(SIZE)
    X_TC = np.linalg.inv(X_CT)
    o, d = X_TC[:3, 3], p_TM[i] - X_TC[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (-half - o) / d, (half - o) / d
    t_near = np.max(np.minimum(t0, t1))
    t_far = np.min(np.maximum(t0, t1))
    return bool(t_near <= t_far and 0.0 < t_near < 1.0)


def test_self_occlusion_and_leaving_the_view_are_flagged(renderer):
    # Turn the target about its y axis: marks go behind the core block. Whenever the ray to
    # a mark's centre crosses the block (independent slab test) the detector must not call
    # it visible, though the projector does (in the image, in front).
    blocked_seen = 0
    for yaw in np.arange(0.0, 360.0, 15.0):
        X_CT = make_pose(rotation_from_rpy(np.deg2rad([20.0, yaw, 0.0])),
                         np.array([0.0, 0.0, 0.45]))
        det = detect_marks(*renderer.render(X_CT), CAM)
        _, _, vis = observe_marks(CAM, np.eye(4), X_CT, P_TM)
        assert vis.all()
        for i in range(8):
            if _ray_blocked_by_core(P_TM, i, X_CT):
                blocked_seen += 1
                assert not det.visible[i], (yaw, i, det.reason)
                assert det.reason[i] in (Reason.OCCLUDED, Reason.MISSING, Reason.TOO_SMALL)
    assert blocked_seen >= 10
    # Shift the target right until its right marks leave the image.
    X_CT = make_pose(np.eye(3), np.array([0.32, 0.0, 0.45]))
    uv, _, vis = observe_marks(CAM, np.eye(4), X_CT, P_TM)
    det = detect_marks(*renderer.render(X_CT), CAM)
    assert not vis.all()
    assert not det.visible[~vis].any()
    near_border = np.abs(uv[:, 0] - CAM.width) < 8 * 800 * MARK_RADIUS_M / 0.45
    assert not det.visible[near_border].any()


def test_detector_ports_are_the_projectors():
    detector = MarkDetector(CAM, 8, 50.0)
    projector = CameraFeatureProjector(CAM, P_TM, 0, np.eye(4), 50.0)

    def ports(system):
        return [(system.get_output_port(i).get_name(), system.get_output_port(i).size())
                for i in range(system.num_output_ports())]

    assert ports(detector) == ports(projector) == [("uv", 16), ("depth", 8), ("visible", 8)]


def test_rendered_case_study_converges_below_a_pixel(tmp_path):
    s = load_scenario("case_study", ["camera.model=rendered", "duration_s=1.4"])
    kin = PumaKinematics()
    task = resolve_task(s, kin)
    result = simulate_task(task, make_law(s, task, kin), stop_after_converged_s=0.1,
                           kinematics=kin)
    assert result.status == "converged", result.message
    assert result.metrics["final_feature_error_px"] < 1.0
    logs = result.logs
    vis = logs["visible"].astype(bool)
    assert vis.all()
    err = np.linalg.norm((logs["uv"] - logs["uv_projected"]).reshape(len(vis), 8, 2), axis=2)
    assert err.max() < 0.3
    assert result.servo.detector is not None and len(result.servo.detector.render_times_s) > 50
    # The camera-view figure and the animation of this run.
    png, gif = write_camera_figures(tmp_path, task, logs, "test", kin, animation=True)
    assert png.stat().st_size > 10_000
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == len(range(0, len(vis), 5))


def test_camera_model_and_image_fault_keys_are_checked():
    with pytest.raises(ScenarioError, match="camera.model"):
        load_scenario("case_study", ["camera.model=raytraced"])
    with pytest.raises(ScenarioError, match="faults.image_noise_std"):
        load_scenario("case_study", ["faults.image_noise_std=2.0"])  # projected camera
    with pytest.raises(ScenarioError, match="faults.image_blur_px"):
        load_scenario("case_study", ["camera.model=rendered", "faults.image_blur_px=-1"])
    s = load_scenario("case_study", ["camera.model=rendered", "faults.image_lighting_change=-0.5"])
    assert resolve_task(s).faults.image_lighting_change == -0.5


def test_detector_pixel_noise_is_seeded_as_the_projectors(renderer):
    from diagrams.mark_detector import detect_frame
    from vision.mark_detection import DetectorParams

    rgba, depth = renderer.render(make_pose(np.eye(3), np.array([0.0, 0.0, 0.45])))
    params = DetectorParams(mark_radius_m=MARK_RADIUS_M)
    _, uv0, _, vis = detect_frame(rgba, depth, CAM, 8, params)
    _, uv1, _, _ = detect_frame(rgba, depth, CAM, 8, params, pixel_noise_px=0.5, seed=4,
                                frame_index=17)
    assert vis.all()
    expected = np.random.default_rng([4, 17]).normal(0.0, 0.5, (8, 2))  # measure_marks' draw
    np.testing.assert_allclose(uv1 - uv0, expected, atol=1e-12)
    img_a = detect_frame(rgba, depth, CAM, 8, params, image_noise_std=3.0, seed=4,
                         frame_index=17)[0]
    img_b = detect_frame(rgba, depth, CAM, 8, params, image_noise_std=3.0, seed=4,
                         frame_index=17)[0]
    np.testing.assert_array_equal(img_a, img_b)
