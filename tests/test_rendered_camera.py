"""The rendered camera: Drake's VTK RgbdSensor + the MarkDetector, against the projection."""

from __future__ import annotations

import colorsys
import dataclasses

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U
from references import chain_at, project_by_hand
from scipy import ndimage

from diagrams.feature_projector import CameraFeatureProjector
from diagrams.mark_detector import MarkDetector, detect_frame
from experiments.report_camera import write_camera_figures
from models.kinematics import PumaKinematics
from models.target import target_marks
from simulation.build import make_law, resolve_task
from simulation.render_camera import (
    BRIGHT,
    DIM,
    MARK_RADIUS_M,
    StaticRenderer,
    core_size,
    detector_params,
    scene_look,
)
from simulation.scenario import ScenarioError, load_scenario
from simulation.simulate import simulate_task
from vision.camera import PinholeCamera
from vision.mark_detection import DetectorParams, Reason, detect_marks, luma, mark_colors
from vision.marks import observe_marks
from vision.transforms import make_pose, rotation_from_rpy

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
SIZE = np.array([0.14, 0.10, 0.08])
P_TM = target_marks(SIZE)


@pytest.fixture(scope="module")
def renderer() -> StaticRenderer:
    return StaticRenderer(CAM, P_TM, SIZE)


@pytest.fixture(scope="module")
def bright_renderer() -> StaticRenderer:
    """The camera as the loop renders it with image faults (the BRIGHT look)."""
    return StaticRenderer(CAM, P_TM, SIZE, look=BRIGHT)


def test_drake_pixel_convention_matches_pinhole_camera():
    # A red mark on the optical axis and an orange one off it, nothing else in view: the
    # rendered blobs' area centroids (pixel j covers [j, j+1)) are the projections, so
    # Drake's CameraInfo(cx, cy) and PinholeCamera's (cx, cy) mean the same thing.
    p = np.array([[0.0, 0.0, 0.0], [0.06, 0.04, 0.0]] + [[0.0, 0.0, -1.0]] * 6)
    r = StaticRenderer(CAM, p, np.full(3, 1e-3), look=BRIGHT)
    rgba, _ = r.render(make_pose(np.eye(3), [0.0, 0.0, 0.40]))
    uv, _ = CAM.project(p[:2] + [0.0, 0.0, 0.40])
    red, green, blue = (rgba[..., i].astype(int) for i in range(3))
    masks = [(red > 40) & (green < 20) & (blue < 20), (red > 40) & (green > 30) & (blue < 20)]
    for mask, expected in zip(masks, uv, strict=True):
        rows, cols = np.nonzero(mask)
        np.testing.assert_allclose([cols.mean() + 0.5, rows.mean() + 0.5], expected, atol=0.15)


@pytest.mark.parametrize("with_depth", [True, False])  # False: colour only, as the loop
def test_render_and_detect_match_the_projection_on_known_poses(renderer, with_depth):
    errors, dz = [], []
    for rpy_deg, xyz in (((0, 0, 0), (0.0, 0.0, 0.45)), ((15, -10, 30), (0.03, -0.02, 0.40)),
                         ((-12, 20, -60), (-0.05, 0.04, 0.55))):
        X_CT = make_pose(rotation_from_rpy(np.deg2rad(rpy_deg)), np.array(xyz))
        rgba, depth = renderer.render(X_CT)
        det = detect_marks(rgba, depth if with_depth else None, CAM)
        uv, Z, vis = observe_marks(CAM, np.eye(4), X_CT, P_TM)
        assert vis.all()
        assert det.visible.sum() >= 7, det.reason
        e = np.linalg.norm(det.uv - uv, axis=1)[det.visible]
        errors.append(e)
        dz.append((det.depth / Z - 1.0)[det.visible])
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e**2)) < 0.1 and e.max() < 0.3
    # With depth: the depth image's 0.2 mm at ~0.45 m; colour only: from the marks' size.
    assert np.abs(np.concatenate(dz)).max() < (4e-4 if with_depth else 0.06)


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


@pytest.mark.parametrize("with_depth", [True, False])
def test_self_occlusion_and_leaving_the_view_are_flagged(renderer, with_depth):
    # Turn the target about its y axis: marks go behind the core block. Whenever the ray to
    # a mark's centre crosses the block (independent slab test) the detector must not call
    # it visible, though the projector does (in the image, in front).
    blocked_seen = 0
    for yaw in np.arange(0.0, 360.0, 15.0):
        X_CT = make_pose(rotation_from_rpy(np.deg2rad([20.0, yaw, 0.0])),
                         np.array([0.0, 0.0, 0.45]))
        rgba, depth = renderer.render(X_CT)
        det = detect_marks(rgba, depth if with_depth else None, CAM)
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
    rgba, depth = renderer.render(X_CT)
    det = detect_marks(rgba, depth if with_depth else None, CAM)
    assert not vis.all()
    assert not det.visible[~vis].any()
    near_border = np.abs(uv[:, 0] - CAM.width) < 8 * 800 * MARK_RADIUS_M / 0.45
    assert not det.visible[near_border].any()


def test_detector_ports_are_the_projectors():
    detector = MarkDetector(CAM, 8, 50.0)
    projector = CameraFeatureProjector(CAM, P_TM, chain_at(np.eye(4)), 50.0)

    def ports(system):
        return [(system.get_output_port(i).get_name(), system.get_output_port(i).size())
                for i in range(system.num_output_ports())]

    assert ports(detector) == ports(projector) == [("uv", 16), ("depth", 8), ("visible", 8)]


def test_the_loop_renders_depth_only_when_something_reads_it():
    # Colour only by default: the detector has no depth_image port, so the RgbdSensor's depth
    # output is connected to nothing and never rendered; with sensing.depth: measured, an
    # image fault (a lighting change alone too) or the bright look it is there and fed by
    # the sensor.
    from simulation.servo import build_servo_diagram

    kin = PumaKinematics()
    for overrides, want in (([], False), (["sensing.depth=measured"], True),
                            (["faults.image_blur_px=0.5"], True),
                            (["faults.image_noise_std=2"], True),
                            (["faults.image_lighting_change=-0.5"], True),
                            (["camera.look=bright"], True),
                            (["camera.look=dim", "faults.image_lighting_change=0.25"], True),
                            (["faults.pixel_noise_px=0.3"], False),  # not an image fault
                            (["sensing.depth=desired"], False)):
        s = load_scenario("case_study", ["camera.model=rendered", *overrides])
        task = resolve_task(s, kin)
        sd = build_servo_diagram(task, make_law(s, task, kin))
        det = sd.detector
        assert (det.depth_image_port is not None) is want, overrides
        names = [det.get_input_port(i).get_name() for i in range(det.num_input_ports())]
        assert names == (["color_image", "depth_image"] if want else ["color_image"])
        # The sensor's outputs that feed a system: colour, and depth only when wanted.
        sensor = sd.diagram.GetSubsystemByName("rgbd_sensor")
        read = {sensor.get_output_port(i).get_name()
                for src, i in sd.diagram.connection_map().values() if src is sensor}
        assert read == ({"color_image", "depth_image_32f"} if want else {"color_image"}), read


def test_the_scene_is_dim_without_image_faults_and_as_before_with_any():
    # DIM: every pixel's luma below FXAA's hard threshold 1/16: marks of luma 0.26 under a
    # light of 0.23 (0.0598, rounded up by at most half a grey level, 0.002), the core 0.2 x
    # 0.23, the unlit background 0.02; the detector's min_value 0.023 (6 grey levels).
    assert 0.26 * 0.23 + 0.5 / 255.0 < 1.0 / 16.0
    assert luma(DIM.marks[:, :3]).max() * DIM.light < 1.0 / 16.0 - 0.5 / 255.0
    np.testing.assert_allclose(DIM.marks, mark_colors(), atol=0)
    assert luma(DIM.core[:3]) * DIM.light < 1.0 / 16.0 and luma(DIM.background) < 1.0 / 16.0
    # BRIGHT, with any image fault: the look before (every hue at HSV value 0.8, a grey 0.45
    # core, background 0.06, light 1, min_value 0.15), so faulted runs are unchanged.
    for k in range(8):
        np.testing.assert_allclose(
            BRIGHT.marks[k, :3], 0.8 * np.array(colorsys.hsv_to_rgb(k / 8.0, 1.0, 1.0)),
            atol=1e-12)
    np.testing.assert_array_equal(BRIGHT.core, [0.45, 0.45, 0.45, 1.0])
    np.testing.assert_array_equal(BRIGHT.background, [0.06, 0.06, 0.06])
    assert (BRIGHT.light, BRIGHT.min_value, DIM.light, DIM.min_value) == (1.0, 0.15, 0.23, 0.023)
    from simulation.servo import build_servo_diagram

    kin = PumaKinematics()
    for overrides, look in (([], DIM), (["faults.image_noise_std=1"], BRIGHT),
                            (["faults.image_blur_px=0.5"], BRIGHT),
                            (["faults.image_lighting_change=-0.3"], BRIGHT),
                            (["faults.image_lighting_change=0.2"], BRIGHT),
                            (["faults.pixel_noise_px=0.3"], DIM),  # not an image fault
                            # camera.look chosen: whatever the faults
                            (["camera.look=bright"], BRIGHT),
                            (["camera.look=dim", "faults.image_noise_std=1"], DIM),
                            (["camera.look=auto", "faults.image_blur_px=0.5"], BRIGHT)):
        s = load_scenario("case_study", ["camera.model=rendered", *overrides])
        task = resolve_task(s, kin)
        assert scene_look(task.faults, task.camera_look) is look, overrides
        sd = build_servo_diagram(task, make_law(s, task, kin))
        assert sd.detector.params.min_value == look.min_value, overrides
        sg = next(sys for sys in sd.diagram.GetSystems() if sys.get_name() == "scene_graph")
        insp = sg.model_inspector()
        paint = {insp.GetName(g): insp.GetPerceptionProperties(g).GetProperty("phong",
                                                                           "diffuse").rgba
                 for g in insp.GetGeometries(sd.target.frame_id, Role.kPerception)}
        np.testing.assert_allclose(paint["target::mark1_render"], look.marks[1], atol=1e-12)
        np.testing.assert_allclose(paint["target::core_render"], look.core, atol=1e-12)
    assert DetectorParams().min_value == DIM.min_value  # the default: the unfaulted camera
    assert load_scenario("case_study", []).camera.look == "auto"
    with pytest.raises(ValueError, match="camera.look"):
        scene_look(task.faults, "shiny")


def test_each_look_renders_its_paint_times_its_light(renderer, bright_renderer):
    # At the centre of a mark facing the light (at the camera) the incidence is ~0, so its
    # brightest pixel is 255 x paint x light per channel (Lambert): within 2.5 % (the pixel
    # centre nearest the ball's sits up to 0.7 px off it, ~10 degrees of incidence at 4 px
    # radius) and a grey level.
    X_CT = make_pose(np.eye(3), np.array([0.0, 0.0, 0.45]))
    uv, _, _ = observe_marks(CAM, np.eye(4), X_CT, P_TM)
    for r, look in ((renderer, DIM), (bright_renderer, BRIGHT)):
        rgba, _ = r.render(X_CT)
        for k in range(8):
            u, v = np.round(uv[k]).astype(int)
            patch = rgba[v - 3:v + 4, u - 3:u + 4, :3].reshape(-1, 3).astype(float)
            peak = patch[np.argmax(patch.max(axis=1))]
            np.testing.assert_allclose(peak, 255.0 * look.marks[k, :3] * look.light,
                                       rtol=0.025, atol=1.0, err_msg=f"{look.name} mark {k}")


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
    assert result.servo.detector is not None and result.servo.renderer.name in ("gl", "vtk")
    assert result.metrics["camera_look"] == "dim"  # no image faults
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


# ------------------------------------------------------------------ MarkDetector, built alone
# The LeafSystem alone, its image inputs fixed to two rendered views: view A (turned 45 deg
# about the target's y axis: mark 6 is behind the core block, by the slab test) and view B
# (every mark in view). References: the hand projection of the marks (the detector's accuracy
# is 0.3 px and 0.2 mm, test_render_and_detect_match_the_projection_on_known_poses), the
# independent occlusion test, `detect_marks` (vision, not the code under test) on the same
# image, and the documented noise draws: pixel noise default_rng([seed, frame]) (as
# measure_marks), dropout default_rng([seed, frame, 1]) (as the projector), image noise
# default_rng([seed, frame, 11]).
PARAMS = DetectorParams(mark_radius_m=MARK_RADIUS_M)
BRIGHT_PARAMS = detector_params(BRIGHT)  # the loop's, with image faults
RATE = 50.0  # Hz: frames at t = k / RATE
VIEW_POSES = {
    "A": make_pose(rotation_from_rpy(np.deg2rad([20.0, 45.0, 0.0])), np.array([0.0, 0.0, 0.45])),
    "B": make_pose(rotation_from_rpy(np.deg2rad([15.0, -10.0, 30.0])),
                   np.array([0.03, -0.02, 0.40])),
}


def _views(renderer, params):
    out = {}
    for name, X_CT in VIEW_POSES.items():
        rgba, depth = renderer.render(X_CT)
        color = ImageRgba8U(CAM.width, CAM.height)
        color.mutable_data[:] = rgba
        depth_image = ImageDepth32F(CAM.width, CAM.height)
        depth_image.mutable_data[:] = depth[..., None]
        p_CM = (X_CT[:3, :3] @ P_TM.T).T + X_CT[:3, 3]
        uv, Z = project_by_hand(CAM, np.eye(4), p_CM)
        blocked = np.array([_ray_blocked_by_core(P_TM, i, X_CT) for i in range(8)])
        out[name] = dict(rgba=rgba, depth=depth, color=color, depth_image=depth_image,
                         uv=uv, Z=Z, visible=~blocked, det=detect_marks(rgba, depth, CAM, params))
    assert out["A"]["visible"].sum() == 7 and out["B"]["visible"].all()
    return out


@pytest.fixture(scope="module")
def views(renderer):
    return _views(renderer, PARAMS)


@pytest.fixture(scope="module")
def bright_views(bright_renderer):
    """The views as the loop renders them with image faults."""
    return _views(bright_renderer, BRIGHT_PARAMS)


def _detector(views, view, **kwargs):
    det = MarkDetector(CAM, 8, RATE, PARAMS, **kwargs)
    ctx = det.CreateDefaultContext()
    _show(det, ctx, views[view])
    return det, ctx, Simulator(det, ctx)


def _show(det, ctx, v):
    det.color_image_port.FixValue(ctx, v["color"])
    det.depth_image_port.FixValue(ctx, v["depth_image"])


def _outputs(det, ctx):
    return (det.uv_port.Eval(ctx).reshape(8, 2), det.depth_port.Eval(ctx),
            det.visible_port.Eval(ctx))


def _assert_frame(det, ctx, v, noise_px=0.0, seed=0, frame=0):
    """The outputs are `v`'s detections with the pixel noise of `frame` (0 at hidden marks)."""
    uv, Z, visible = _outputs(det, ctx)
    d = v["det"]
    noise = np.random.default_rng([seed, frame]).normal(0.0, noise_px, (8, 2))
    np.testing.assert_array_equal(visible, d.visible.astype(float))
    np.testing.assert_allclose(uv, np.where(d.visible[:, None], d.uv + noise, 0.0), atol=1e-12)
    np.testing.assert_array_equal(Z, d.depth)


def test_mark_detector_outputs_are_the_projections_of_the_rendered_marks_held_per_frame(views):
    det, ctx, sim = _detector(views, "A")
    sim.Initialize()
    for step, (t, view) in enumerate(((None, "A"), (1e-3, "A"), (0.02 - 1e-6, "A"),
                                      (0.02 + 1e-6, "B"), (0.04 - 1e-6, "B"))):
        if t is not None:
            sim.AdvanceTo(t)
        if step == 1:  # after the sample at t = 0: the next frame (t = 1 / RATE) sees B
            _show(det, ctx, views["B"])
        v = views[view]
        uv, Z, visible = _outputs(det, ctx)
        # Against the independent geometry: the slab occlusion test and the hand projection.
        np.testing.assert_array_equal(visible, v["visible"].astype(float))
        m = v["visible"]
        assert np.abs(uv[m] - v["uv"][m]).max() < 0.3
        assert np.abs(Z[m] - v["Z"][m]).max() < 2e-4
        np.testing.assert_array_equal(uv[~m], 0.0)
        _assert_frame(det, ctx, v)  # and exactly detect_marks' answer on the image
    # The track state (Context, not Python attributes) holds the last two measured frames:
    # B (t = 1 / RATE) and A (t = 0), each exactly detect_marks' answer on its image.
    track = det.track(ctx)
    for key, view in (("last", "B"), ("prev", "A")):
        d = views[view]["det"]
        np.testing.assert_allclose(track[f"uv_{key}"], d.uv, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(track[f"visible_{key}"], d.visible.astype(float))
    np.testing.assert_array_equal(track["Z_last"], views["B"]["det"].depth)
    # The outputs are state: no input feeds through to them within a step.
    assert not det.HasAnyDirectFeedthrough()


def test_mark_detector_with_latency_delays_every_output_and_seeds_noise_by_frame(views):
    """latency 2, pixel noise 0.4 px, the default seed (0): after frame k the outputs are
    the frame taken at k - 2 (the first frame until then), with that frame's noise draw."""
    det, ctx, sim = _detector(views, "A", noise_px=0.4, latency_frames=2)
    sim.Initialize()
    _assert_frame(det, ctx, views["A"], 0.4, frame=0)
    shown = {}
    for k in range(6):
        view = "AB"[k % 2]
        shown[k] = view
        if k:
            sim.AdvanceTo(k / RATE - 0.005)
        _show(det, ctx, views[view])
        sim.AdvanceTo(k / RATE + 1e-4)
        j = max(k - 2, 0)
        _assert_frame(det, ctx, views[shown[j]], 0.4, frame=j)


def test_mark_detector_dropout_holds_the_last_delivered_frame(views):
    """dropout 0.5, seed 7: frame k is dropped when default_rng([7, k, 1]).random() < 0.5;
    a dropped frame's outputs repeat the last delivered one (noise makes frames distinct)."""
    det, ctx, sim = _detector(views, "A", noise_px=0.3, dropout=0.5, seed=7)
    sim.Initialize()
    dropped = [np.random.default_rng([7, k, 1]).random() < 0.5 for k in range(11)]
    assert any(dropped[1:]) and not all(dropped[1:])
    last = (0, "A")  # the initialization's frame
    for k in range(11):
        view = "AB"[k % 2]
        if k:
            sim.AdvanceTo(k / RATE - 0.005)
        _show(det, ctx, views[view])
        sim.AdvanceTo(k / RATE + 1e-4)
        if not dropped[k]:
            last = (k, view)
        _assert_frame(det, ctx, views[last[1]], 0.3, seed=7, frame=last[0])


def _faulted_by_hand(rgba, noise_std, blur_px, seed, frame):
    """The image faults written out: blur (scipy, edges repeated), then float32 Gaussian noise
    from default_rng([seed, frame, 11]), rounded and clipped to 8 bits."""
    img = rgba[..., :3].astype(np.float32)
    if blur_px:
        img = ndimage.gaussian_filter(img, sigma=(blur_px, blur_px, 0.0), mode="nearest")
    if noise_std:
        rng = np.random.default_rng([seed, frame, 11])
        img = img + rng.normal(0.0, noise_std, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_detect_frame_applies_the_seeded_image_faults_and_pixel_noise(bright_views):
    v = bright_views["A"]
    rgba, depth = v["rgba"], v["depth"]
    # Defaults: no fault at all, the image and detections unchanged.
    img, uv, Z, vis = detect_frame(rgba, depth, CAM, 8, BRIGHT_PARAMS)
    np.testing.assert_array_equal(img, rgba[..., :3])
    np.testing.assert_array_equal(uv, v["det"].uv)
    np.testing.assert_array_equal(Z, v["det"].depth)
    np.testing.assert_array_equal(vis, v["det"].visible)
    # Asked for 6 marks: the first six colours' detections, nothing of marks 6 and 7.
    _, uv6, Z6, vis6 = detect_frame(rgba, depth, CAM, 6, BRIGHT_PARAMS)
    assert uv6.shape == (6, 2) and Z6.shape == vis6.shape == (6,)
    np.testing.assert_array_equal(uv6, v["det"].uv[:6])
    np.testing.assert_array_equal(vis6, v["det"].visible[:6])
    # Pixel noise with the default seed and frame (0, 0); the hidden mark stays at 0.
    _, uv, _, vis = detect_frame(rgba, depth, CAM, 8, BRIGHT_PARAMS, pixel_noise_px=0.5)
    noise = np.random.default_rng([0, 0]).normal(0.0, 0.5, (8, 2))
    assert not vis.all()
    np.testing.assert_allclose(uv, np.where(vis[:, None], v["det"].uv + noise, 0.0), atol=1e-12)
    # Image noise below one grey level, and blur: the image is the hand-faulted one, and the
    # detections are detect_marks' on it.
    for noise_std, blur_px in ((0.5, 0.0), (0.0, 1.2), (2.0, 0.8)):
        img, uv, Z, vis = detect_frame(rgba, depth, CAM, 8, BRIGHT_PARAMS,
                                       image_noise_std=noise_std, image_blur_px=blur_px,
                                       seed=5, frame_index=3)
        ref = _faulted_by_hand(rgba, noise_std, blur_px, 5, 3)
        assert np.abs(ref.astype(int) - rgba[..., :3]).max() > 0  # the faults change pixels
        np.testing.assert_array_equal(img, ref)
        d = detect_marks(ref, depth, CAM, BRIGHT_PARAMS)
        assert d.visible.sum() == 7  # the 7 marks of view A in sight are found in the faults
        np.testing.assert_array_equal(uv, d.uv)
        np.testing.assert_array_equal(vis, d.visible)


def test_mark_detector_passes_its_image_faults_params_and_frame_index_to_detection(
        bright_views):
    """image noise 2 grey levels, blur 0.8 px, seed 5, and non-default DetectorParams (plain
    centroids): each frame's outputs are detect_marks' (with those params) on the image
    faulted by hand with that frame's seed."""
    params = dataclasses.replace(BRIGHT_PARAMS, cone_correction=False)
    det = MarkDetector(CAM, 8, RATE, params, image_noise_std=2.0, image_blur_px=0.8, seed=5)
    ctx = det.CreateDefaultContext()
    _show(det, ctx, bright_views["B"])
    sim = Simulator(det, ctx)
    sim.Initialize()
    for k in (0, 1, 2):
        if k:
            sim.AdvanceTo(k / RATE + 1e-4)
        ref = detect_marks(_faulted_by_hand(bright_views["B"]["rgba"], 2.0, 0.8, 5, k),
                           bright_views["B"]["depth"], CAM, params)
        uv, Z, visible = _outputs(det, ctx)
        assert ref.visible.all()  # all 8 found in the faulted view B
        np.testing.assert_array_equal(visible, ref.visible.astype(float))
        np.testing.assert_array_equal(uv, ref.uv)
        np.testing.assert_array_equal(Z, ref.depth)
        # The params matter here: the default (cone-corrected) centres differ.
        assert np.abs(uv - detect_marks(_faulted_by_hand(bright_views["B"]["rgba"], 2.0, 0.8, 5, k),
                                        bright_views["B"]["depth"], CAM,
                                        BRIGHT_PARAMS).uv).max() > 1e-3


@pytest.mark.parametrize("camera_model", ["projected", "rendered"])
def test_meshcat_draws_the_target_the_camera_sees(camera_model):
    """On the target frame, the illustration role (what Meshcat draws) holds, besides the
    desired-pose frustum (cylinders): with the rendered camera exactly the rendered geometry
    (8 spheres of MARK_RADIUS_M in the marks' colours and the core block, each with the
    perception role and the same colour); with the projected camera the larger 8 mm marks and
    the box, with no perception role."""
    from pydrake.geometry import Box, Role, Sphere

    from simulation.servo import build_servo_diagram

    s = load_scenario("case_study", [f"camera.model={camera_model}"])
    kin = PumaKinematics()
    task = resolve_task(s, kin)
    d = build_servo_diagram(task, make_law(s, task, kin))
    sg = next(sys for sys in d.diagram.GetSystems() if sys.get_name() == "scene_graph")
    insp = sg.model_inspector()
    drawn = insp.GetGeometries(d.target.frame_id, Role.kIllustration)
    spheres = [g for g in drawn if isinstance(insp.GetShape(g), Sphere)]
    boxes = [g for g in drawn if isinstance(insp.GetShape(g), Box)]
    assert len(spheres) == 8 and len(boxes) == 1
    radius = MARK_RADIUS_M if camera_model == "rendered" else 0.008
    box = core_size(task.target_size_m) if camera_model == "rendered" else task.target_size_m
    np.testing.assert_allclose([insp.GetShape(g).radius() for g in spheres], radius)
    np.testing.assert_allclose(insp.GetShape(boxes[0]).size(), box)
    for g in spheres + boxes:
        perception = insp.GetPerceptionProperties(g)
        assert (perception is not None) == (camera_model == "rendered")
        if perception is not None:
            seen = perception.GetProperty("phong", "diffuse")
            drawn_rgba = insp.GetIllustrationProperties(g).GetProperty("phong", "diffuse")
            np.testing.assert_array_equal(seen.rgba, drawn_rgba.rgba)
