"""The rendered camera: a VTK render engine, perception geometry and a Drake RgbdSensor.

`add_rendered_camera` adds, to a servo diagram's builder:
- perception geometry on the target frame (with the illustration role too, so that Meshcat
  draws what the camera sees): the 8 marks as spheres of radius MARK_RADIUS_M in
  the hues of `vision.mark_detection.MARK_HUES_DEG`, and a grey core block (the box shrunk
  by CORE_INSET_M per side, so that no mark sphere is embedded in it; with the nominal box
  the marks sit on corners, edges and faces, and the box would cut them);
- a render engine, RenderEngineGl ("gl") or RenderEngineVtk ("vtk") (`camera.renderer`:
  auto | gl | vtk, resolved by `choose_renderer`), with one point light at the camera centre
  (frame "camera") and a near-black background, in one of two looks (`SceneLook`, below);
- an RgbdSensor on the camera body at X_BC. The camera is described by Drake's own
  `CameraConfig` (`camera_config`: intrinsics (fx, fy, cx, cy) and size from the same
  PinholeCamera, clipping and depth range, the renderer's name, class and parameters, the
  background), and its colour and depth cameras come from `CameraConfig.MakeCameras()`
  (Drake's and `vision.camera`'s pixel conventions coincide: pixel j covers [j, j+1),
  tested). `ApplyCameraConfig` itself is not used: it also adds LCM image publishers and
  wraps the sensor in a zero-order hold at `fps` (one frame of delay unless the detector's
  sample is moved); see docs/rendered_camera.md.

RenderEngineGl needs an X display (`simulation.x_display`: $DISPLAY or a virtual Xvfb this
process starts and always stops); RenderEngineVtk renders headless (EGL). One process
renders with one of them: GL's GLX context and VTK's EGL one in the same process fail
(X_GLXMakeCurrent: BadAccess, which ends the process), so once a process has rendered with
one, `auto` keeps it and asking for the other is an error.
FXAA: RenderEngineVtk's colour pass ends with VTK's FXAA anti-aliasing, which no
RenderEngineVtkParams switches off; RenderEngineGl has none. FXAA leaves a pixel alone when
the luma range of it and its 4 neighbours is below max(1/16, 1/8 x their largest luma)
(vtkFXAAFilterFS.glsl, VTK's default thresholds). Without image faults the scene has the
DIM look: the marks painted at one luma (`vision.mark_detection.MARK_LUMA`, 0.26), a dark
core and background, a light of 0.23, so a mark renders at luma <= 0.060 and the rest below
that: every luma range in the image is below 1/16, FXAA never acts, and both engines give
the same image (measured: the same detections to 0.03 px along the case study). With any
image fault it has the BRIGHT look, the one before (every hue at HSV value 0.8, light 1, the
marks' channels at 204 grey levels): the faults are in grey levels (noise) or act on the
light, and the dim marks' brightest channels reach only 21-59 levels (with noise 3 a third
of the mark views were lost, measured), so a faulted run renders and detects as before.
`scene_look(faults)` picks the look; the detector's parameters come with it
(`detector_params`).
The camera frustum drawn for Meshcat is removed from the perception role (it lies on the
image's corner rays). The arm's own visual geometry keeps its perception role: if the arm
ever enters the view, it occludes, as it would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Box,
    GeometryInstance,
    LightParameter,
    MakePhongIllustrationProperties,
    MakeRenderEngineGl,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderEngineGlParams,
    RenderEngineVtkParams,
    RenderLabel,
    Rgba,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, CameraInfo, RgbdSensor

from simulation.x_display import DisplayError, ensure_x_display
from vision.camera import PinholeCamera
from vision.mark_detection import MARK_HUES_DEG, DetectorParams, hue_rgb, mark_colors

RENDERERS = ("auto", "gl", "vtk")  # camera.renderer
ENGINE_CLASS = {"gl": "RenderEngineGl", "vtk": "RenderEngineVtk"}
MARK_RADIUS_M = 0.0025
CORE_SCALE = 0.5  # the rendered core block has this fraction of the box's edge lengths
CLIPPING_M = (0.02, 10.0)
DEPTH_RANGE_M = (0.03, 8.0)


@dataclass(frozen=True)
class SceneLook:
    """How the rendered target looks (module doc): the marks' paint (8, 4) RGBA, the core
    block's (4,) (neutral grey: no hue, never a mark), the background (3,) (the clear colour,
    not lit), the light's intensity at the camera, the detector's min_value (HSV value in
    [0, 1]) for these images, and the gain the figures show the image with."""

    name: str
    marks: np.ndarray
    core: np.ndarray
    background: np.ndarray
    light: float
    min_value: float
    display_gain: float = 1.0


# No image faults: every pixel's luma < 1/16 (marks 0.26 x 0.23 = 0.0598, core 0.046,
# background 0.02), so VTK's FXAA never acts; min_value 6 grey levels (the marks' brightest
# channels peak at 21-59).
DIM = SceneLook("dim", mark_colors(), np.array([0.2, 0.2, 0.2, 1.0]), np.full(3, 0.02),
                light=0.23, min_value=0.023, display_gain=3.5)
# Image faults: the look before issue 25's fourth round (each hue at HSV value 0.8, peaks at
# 204 grey levels), so faulted runs render and detect as they did.
BRIGHT = SceneLook("bright", np.array([[*hue_rgb(h), 1.0] for h in MARK_HUES_DEG]),
                   np.array([0.45, 0.45, 0.45, 1.0]), np.full(3, 0.06), light=1.0,
                   min_value=0.15)


@dataclass(frozen=True)
class RendererChoice:
    """The render engine a run uses ("gl" | "vtk") and why (for the run summary)."""

    name: str
    reason: str

    def __str__(self) -> str:
        return f"{self.name} ({self.reason})"


_family_in_use: str | None = None  # the engine this process has rendered with


def choose_renderer(requested: str = "auto") -> RendererChoice:
    """Resolve camera.renderer: "vtk"; "gl" (an X display: $DISPLAY or a virtual one started
    here, else DisplayError); "auto": the engine this process already renders with, else gl
    when an X display exists or can be started, else vtk. Raises ValueError on a request
    that the process cannot serve (an unknown name, or the other engine than the one in use).
    """
    if requested not in RENDERERS:
        raise ValueError(f"camera.renderer: must be one of {RENDERERS}, got {requested!r}")
    if requested == "auto" and _family_in_use is not None:
        return RendererChoice(_family_in_use, "auto: the engine this process renders with")
    if requested != "auto" and _family_in_use not in (None, requested):
        raise ValueError(
            f"camera.renderer={requested}: this process already renders with "
            f"{ENGINE_CLASS[_family_in_use]}, and Drake's GL and VTK engines cannot share a "
            f"process (GLX against EGL); use one renderer per process")
    if requested == "vtk":
        return RendererChoice("vtk", "RenderEngineVtk, headless EGL")
    try:
        display = ensure_x_display()
    except DisplayError as e:
        if requested == "gl":
            raise DisplayError(f"camera.renderer=gl needs an X display: {e}") from e
        return RendererChoice("vtk", f"auto: no X display for gl ({e})")
    prefix = "auto: " if requested == "auto" else ""
    return RendererChoice("gl", f"{prefix}RenderEngineGl on X display {display.name}, "
                                f"{display.origin}")


def core_size(size_m: np.ndarray) -> np.ndarray:
    """Edge lengths (3,) m of the rendered core block of a target box of size size_m."""
    return CORE_SCALE * np.asarray(size_m, float)


def scene_look(faults, requested: str = "auto") -> SceneLook:
    """The look of a run (camera.look): "dim" DIM, "bright" BRIGHT; "auto" picks by these
    faults (`faults.image_noise_std`, `image_blur_px`, `image_lighting_change`): DIM without
    image faults (FXAA never acts), BRIGHT with any."""
    if requested == "dim":
        return DIM
    if requested == "bright":
        return BRIGHT
    if requested != "auto":
        raise ValueError(f"camera.look: must be one of auto, dim, bright, got {requested!r}")
    faulted = (faults.image_noise_std > 0 or faults.image_blur_px > 0
               or faults.image_lighting_change != 0)
    return BRIGHT if faulted else DIM


def detector_params(look: SceneLook = DIM) -> DetectorParams:
    """The detector's parameters for images of `look`: the marks' radius, the look's
    min_value."""
    return DetectorParams(mark_radius_m=MARK_RADIUS_M, min_value=look.min_value)


def _light(lighting_change: float, intensity: float = 1.0) -> LightParameter:
    if not -1.0 < lighting_change <= 4.0:
        raise ValueError(f"lighting_change must be in (-1, 4], got {lighting_change}")
    return LightParameter(type="point", frame="camera", position=[0.0, 0.0, 0.0],
                          intensity=intensity * (1.0 + lighting_change))


def make_render_engine_params(lighting_change: float = 0.0, renderer: str = "vtk",
                              look: SceneLook = DIM
                              ) -> RenderEngineVtkParams | RenderEngineGlParams:
    """The engine's parameters: one point light at the camera centre, intensity
    look.light x (1 + lighting_change), the look's background. renderer: "vtk" | "gl"."""
    light = _light(lighting_change, look.light)
    if renderer == "gl":
        return RenderEngineGlParams(default_clear_color=Rgba(*look.background), lights=[light])
    if renderer == "vtk":
        return RenderEngineVtkParams(default_clear_color=look.background, lights=[light])
    raise ValueError(f"renderer: expected gl or vtk, got {renderer!r}")


def camera_config(camera: PinholeCamera, rate_hz: float, renderer: str = "vtk",
                  lighting_change: float = 0.0, look: SceneLook = DIM) -> CameraConfig:
    """Drake's CameraConfig of the rendered camera: the PinholeCamera's size and
    intrinsics, colour and depth, clipping and depth range, and the render engine's name
    (= `renderer`), class and parameters (`make_render_engine_params`)."""
    return CameraConfig(
        width=camera.width, height=camera.height,
        focal=CameraConfig.FocalLength(x=camera.fx, y=camera.fy),
        center_x=camera.cx, center_y=camera.cy,
        clipping_near=CLIPPING_M[0], clipping_far=CLIPPING_M[1],
        z_near=DEPTH_RANGE_M[0], z_far=DEPTH_RANGE_M[1],
        renderer_name=renderer,
        renderer_class=make_render_engine_params(lighting_change, renderer, look),
        background=Rgba(*look.background, 1.0), name="camera", fps=float(rate_hz),
        rgb=True, depth=True, label=False)


def add_renderer(scene_graph: SceneGraph, config: CameraConfig) -> None:
    """Add the render engine that `config` names (class and parameters) to scene_graph."""
    global _family_in_use
    if scene_graph.HasRenderer(config.renderer_name):
        return
    params = config.renderer_class
    if isinstance(params, RenderEngineGlParams):
        engine, family = MakeRenderEngineGl(params), "gl"
    elif isinstance(params, RenderEngineVtkParams):
        engine, family = MakeRenderEngineVtk(params), "vtk"
    else:
        raise ValueError(f"renderer_class {params!r}: expected RenderEngineGlParams or "
                         f"RenderEngineVtkParams")
    if _family_in_use not in (None, family):
        raise ValueError(f"this process already renders with {ENGINE_CLASS[_family_in_use]}; "
                         f"{ENGINE_CLASS[family]} cannot share the process")
    _family_in_use = family
    scene_graph.AddRenderer(config.renderer_name, engine)


def perception_properties(rgba: np.ndarray, label: int) -> PerceptionProperties:
    props = PerceptionProperties()
    props.AddProperty("phong", "diffuse", Rgba(*np.asarray(rgba, float)))
    props.AddProperty("label", "id", RenderLabel(int(label)))
    return props


def add_target_perception_geometry(
    scene_graph: SceneGraph, source_id, frame_id, p_TM: np.ndarray, size_m: np.ndarray,
    look: SceneLook = DIM,
) -> None:
    """Register the marks (spheres) and the core block on frame_id, painted as `look` says,
    with the perception role and the illustration role (Meshcat then draws exactly what the
    camera renders)."""
    if not 1 <= len(p_TM) <= len(look.marks):
        raise ValueError(f"at most {len(look.marks)} distinguishable marks, got {len(p_TM)}")
    core = GeometryInstance(RigidTransform(), Box(*core_size(size_m)), "target::core_render")
    core.set_perception_properties(perception_properties(look.core, 100))
    core.set_illustration_properties(MakePhongIllustrationProperties(look.core))
    scene_graph.RegisterGeometry(source_id, frame_id, core)
    for i, (p, rgba) in enumerate(zip(p_TM, look.marks[:len(p_TM)], strict=True)):
        geom = GeometryInstance(RigidTransform(p), Sphere(MARK_RADIUS_M), f"target::mark{i}_render")
        geom.set_perception_properties(perception_properties(rgba, 101 + i))
        geom.set_illustration_properties(MakePhongIllustrationProperties(np.asarray(rgba, float)))
        scene_graph.RegisterGeometry(source_id, frame_id, geom)


def remove_frustum_from_perception(scene_graph: SceneGraph, plant: MultibodyPlant) -> None:
    """Take the Meshcat frustum cylinders (named 'frustum*') out of the perception role."""
    inspector = scene_graph.model_inspector()
    source = plant.get_source_id()
    for gid in inspector.GetAllGeometryIds():
        if "frustum" in inspector.GetName(gid) and inspector.GetPerceptionProperties(gid):
            scene_graph.RemoveRole(source, gid, Role.kPerception)


def camera_info(camera: PinholeCamera) -> CameraInfo:
    """Drake CameraInfo with the PinholeCamera's intrinsics (same pixel convention)."""
    return CameraInfo(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)


def make_rgbd_sensor(parent_frame_id, X_PC: RigidTransform, config: CameraConfig
                     ) -> RgbdSensor:
    """An RgbdSensor at X_PC on the geometry frame parent_frame_id, with the colour and
    depth cameras of `config` (CameraConfig.MakeCameras)."""
    color, depth = config.MakeCameras()
    return RgbdSensor(parent_frame_id, X_PC, color, depth)


def add_rendered_camera(
    builder: DiagramBuilder,
    scene_graph: SceneGraph,
    plant: MultibodyPlant,
    camera_body,
    X_BC: np.ndarray,
    config: CameraConfig,
    target,
    p_TM: np.ndarray,
    size_m: np.ndarray,
    look: SceneLook = DIM,
) -> RgbdSensor:
    """Renderer + perception geometry (painted as `look`) + RgbdSensor on the camera; returns
    the sensor.

    `config` is the camera's CameraConfig (`camera_config`); `target` is the diagram's
    TargetPose (its source_id and frame_id carry the geometry). The sensor's images are
    computed on demand: the MarkDetector evaluates them once per camera frame in its periodic
    update, so the scene is rendered at the camera rate.
    """
    add_renderer(scene_graph, config)
    add_target_perception_geometry(scene_graph, target.source_id, target.frame_id, p_TM, size_m,
                                   look)
    remove_frustum_from_perception(scene_graph, plant)
    frame_id = plant.GetBodyFrameIdOrThrow(camera_body.index())
    sensor = builder.AddNamedSystem("rgbd_sensor",
                                    make_rgbd_sensor(frame_id, RigidTransform(X_BC), config))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


class StaticRenderer:
    """Render the target alone (no arm) from given camera poses: the renderer and sensor of
    the loop, in a diagram of a SceneGraph and an RgbdSensor on the world frame. Used by the
    tests, the accuracy benchmark and the figures.

    render(X_CT) -> (rgba (H, W, 4) uint8, depth (H, W) float32 m) for the target at X_CT
    (4x4) in the camera frame; render_color(X_CT) -> rgba only (no depth pass, as the loop
    without measured depth). renderer: camera.renderer (auto | gl | vtk); the engine used
    is `self.renderer` (a RendererChoice). look: the scene's look (`scene_look`; default the
    unfaulted loop's, DIM); `self.params` the detector's parameters for it.
    """

    def __init__(self, camera: PinholeCamera, p_TM: np.ndarray, size_m: np.ndarray,
                 lighting_change: float = 0.0, renderer: str = "auto",
                 rate_hz: float = 50.0, look: SceneLook = DIM) -> None:
        from pydrake.geometry import FramePoseVector, GeometryFrame

        self.renderer = choose_renderer(renderer)
        self.look = look
        self.params = detector_params(look)
        config = camera_config(camera, rate_hz, self.renderer.name, lighting_change, look)
        builder = DiagramBuilder()
        self.scene_graph = builder.AddSystem(SceneGraph())
        add_renderer(self.scene_graph, config)
        self.source_id = self.scene_graph.RegisterSource("target")
        self.frame_id = self.scene_graph.RegisterFrame(self.source_id, GeometryFrame("target"))
        add_target_perception_geometry(self.scene_graph, self.source_id, self.frame_id,
                                       np.asarray(p_TM, float), size_m, look)
        self.sensor = builder.AddSystem(
            make_rgbd_sensor(self.scene_graph.world_frame_id(), RigidTransform(), config))
        builder.Connect(self.scene_graph.get_query_output_port(),
                        self.sensor.query_object_input_port())
        builder.ExportInput(self.scene_graph.get_source_pose_port(self.source_id), "poses")
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._poses = FramePoseVector()
        self._sensor_context = self.sensor.GetMyContextFromRoot(self.context)

    def render_color(self, X_CT: np.ndarray) -> np.ndarray:
        self._poses.clear()
        self._poses.set_value(self.frame_id, RigidTransform(np.asarray(X_CT, float)))
        self.diagram.get_input_port(0).FixValue(self.context, self._poses)
        return np.array(self.sensor.color_image_output_port().Eval(self._sensor_context).data)

    def render(self, X_CT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rgba = self.render_color(X_CT)
        depth = np.array(
            self.sensor.depth_image_32F_output_port().Eval(self._sensor_context).data)[..., 0]
        return rgba, depth


def add_rendered_detector(builder: DiagramBuilder, scene_graph: SceneGraph, plant, camera_body,
                          X_BC: np.ndarray, task, target):
    """The rendered camera of a ServoTask: renderer + RgbdSensor + MarkDetector, wired.

    Returns (the MarkDetector (outputs uv, depth, visible, as CameraFeatureProjector's), the
    RendererChoice of task.camera_renderer).
    """
    from diagrams.mark_detector import MarkDetector

    choice = choose_renderer(task.camera_renderer)
    look = scene_look(task.faults, task.camera_look)
    config = camera_config(task.camera, task.rate_hz, choice.name,
                           task.faults.image_lighting_change, look)
    sensor = add_rendered_camera(builder, scene_graph, plant, camera_body, X_BC, config,
                                 target, task.p_TM, task.target_size_m, look)
    f = task.faults
    detector = builder.AddSystem(MarkDetector(
        task.camera, task.num_points, task.rate_hz, detector_params(look),
        f.image_noise_std, f.image_blur_px, f.pixel_noise_px, f.latency_frames, f.dropout,
        task.seed, depth_image=needs_depth_image(task)))
    builder.Connect(sensor.color_image_output_port(), detector.color_image_port)
    if detector.depth_image_port is not None:
        builder.Connect(sensor.depth_image_32F_output_port(), detector.depth_image_port)
    return detector, choice


def needs_depth_image(task) -> bool:
    """Whether the rendered loop of a ServoTask renders depth: when a law reads measured
    depth (sensing.depth: measured), with any image fault (blur, noise or a lighting change)
    or the BRIGHT look (`camera.look`): the detector's colour-only occluder test is exact
    only on the unfaulted DIM images. Under blur or noise it misfires; on BRIGHT images
    VTK's FXAA darkens the marks' edges (with a lighting change of -50 % it hid 50 of 2000
    mark views of the case study, none with the depth test; measured:
    docs/rendered_camera.md). Else colour only (the depth pass costs ~2-4 ms a frame with gl).
    """
    f = task.faults
    return (task.sensing.depth == "measured" or f.image_noise_std > 0 or f.image_blur_px > 0
            or f.image_lighting_change != 0 or scene_look(f, task.camera_look) is BRIGHT)
