"""The rendered camera: a VTK render engine, perception geometry and a Drake RgbdSensor.

`add_rendered_camera` adds, to a servo diagram's builder:
- perception geometry on the target frame (with the illustration role too, so that Meshcat
  draws what the camera sees): the 8 marks as spheres of radius MARK_RADIUS_M in
  the hues of `vision.mark_detection.MARK_HUES_DEG`, and a grey core block (the box shrunk
  by CORE_INSET_M per side, so that no mark sphere is embedded in it; with the nominal box
  the marks sit on corners, edges and faces, and the box would cut them);
- a RenderEngineVtk ("vtk") with one point light at the camera centre (frame "camera") and
  a near-black background;
- an RgbdSensor on the camera body at X_BC, with CameraInfo (fx, fy, cx, cy) taken from the
  same PinholeCamera (Drake's and `vision.camera`'s pixel conventions coincide: pixel j
  covers [j, j+1), tested), colour and depth at the size of that camera.
The camera frustum drawn for Meshcat is removed from the perception role (it lies on the
image's corner rays). The arm's own visual geometry keeps its perception role: if the arm
ever enters the view, it occludes, as it would.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    GeometryInstance,
    LightParameter,
    MakePhongIllustrationProperties,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderCameraCore,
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
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from vision.camera import PinholeCamera
from vision.mark_detection import mark_colors

RENDERER = "vtk"
MARK_RADIUS_M = 0.0025
CORE_SCALE = 0.5  # the rendered core block has this fraction of the box's edge lengths
CORE_COLOR = np.array([0.45, 0.45, 0.45, 1.0])  # neutral grey: no hue, never a mark
BACKGROUND = np.array([0.06, 0.06, 0.06])
CLIPPING_M = (0.02, 10.0)
DEPTH_RANGE_M = (0.03, 8.0)


def core_size(size_m: np.ndarray) -> np.ndarray:
    """Edge lengths (3,) m of the rendered core block of a target box of size size_m."""
    return CORE_SCALE * np.asarray(size_m, float)


def make_render_engine_params(lighting_change: float = 0.0) -> RenderEngineVtkParams:
    """VTK parameters: one point light at the camera centre, intensity 1 + lighting_change."""
    if not -1.0 < lighting_change <= 4.0:
        raise ValueError(f"lighting_change must be in (-1, 4], got {lighting_change}")
    light = LightParameter(type="point", frame="camera", position=[0.0, 0.0, 0.0],
                           intensity=1.0 + lighting_change)
    return RenderEngineVtkParams(default_clear_color=BACKGROUND, lights=[light])


def perception_properties(rgba: np.ndarray, label: int) -> PerceptionProperties:
    props = PerceptionProperties()
    props.AddProperty("phong", "diffuse", Rgba(*np.asarray(rgba, float)))
    props.AddProperty("label", "id", RenderLabel(int(label)))
    return props


def add_target_perception_geometry(
    scene_graph: SceneGraph, source_id, frame_id, p_TM: np.ndarray, size_m: np.ndarray
) -> None:
    """Register the marks (spheres) and the core block on frame_id with the perception role
    and the illustration role (Meshcat then draws exactly what the camera renders)."""
    core = GeometryInstance(RigidTransform(), Box(*core_size(size_m)), "target::core_render")
    core.set_perception_properties(perception_properties(CORE_COLOR, 100))
    core.set_illustration_properties(MakePhongIllustrationProperties(CORE_COLOR))
    scene_graph.RegisterGeometry(source_id, frame_id, core)
    for i, (p, rgba) in enumerate(zip(p_TM, mark_colors(len(p_TM)), strict=True)):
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


def make_rgbd_sensor(parent_frame_id, X_PC: RigidTransform, camera: PinholeCamera
                     ) -> RgbdSensor:
    """An RgbdSensor at X_PC on the geometry frame parent_frame_id (colour and depth)."""
    core = RenderCameraCore(RENDERER, camera_info(camera), ClippingRange(*CLIPPING_M),
                            RigidTransform())
    return RgbdSensor(parent_frame_id, X_PC, ColorRenderCamera(core),
                      DepthRenderCamera(core, DepthRange(*DEPTH_RANGE_M)))


def add_rendered_camera(
    builder: DiagramBuilder,
    scene_graph: SceneGraph,
    plant: MultibodyPlant,
    camera_body,
    X_BC: np.ndarray,
    camera: PinholeCamera,
    target,
    p_TM: np.ndarray,
    size_m: np.ndarray,
    lighting_change: float = 0.0,
) -> RgbdSensor:
    """Renderer + perception geometry + RgbdSensor on the camera; returns the sensor.

    `target` is the diagram's TargetPose (its source_id and frame_id carry the geometry).
    The sensor's images are computed on demand: the MarkDetector evaluates them once per
    camera frame in its periodic update, so the scene is rendered at the camera rate.
    """
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(
            make_render_engine_params(lighting_change)))
    add_target_perception_geometry(scene_graph, target.source_id, target.frame_id, p_TM, size_m)
    remove_frustum_from_perception(scene_graph, plant)
    frame_id = plant.GetBodyFrameIdOrThrow(camera_body.index())
    sensor = builder.AddNamedSystem("rgbd_sensor",
                                    make_rgbd_sensor(frame_id, RigidTransform(X_BC), camera))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


class StaticRenderer:
    """Render the target alone (no arm) from given camera poses: the renderer and sensor of
    the loop, in a diagram of a SceneGraph and an RgbdSensor on the world frame. Used by the
    tests, the accuracy benchmark and the figures.

    render(X_CT) -> (rgba (H, W, 4) uint8, depth (H, W) float32 m) for the target at X_CT
    (4x4) in the camera frame.
    """

    def __init__(self, camera: PinholeCamera, p_TM: np.ndarray, size_m: np.ndarray,
                 lighting_change: float = 0.0) -> None:
        from pydrake.geometry import FramePoseVector, GeometryFrame

        builder = DiagramBuilder()
        self.scene_graph = builder.AddSystem(SceneGraph())
        self.scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(
            make_render_engine_params(lighting_change)))
        self.source_id = self.scene_graph.RegisterSource("target")
        self.frame_id = self.scene_graph.RegisterFrame(self.source_id, GeometryFrame("target"))
        add_target_perception_geometry(self.scene_graph, self.source_id, self.frame_id,
                                       np.asarray(p_TM, float), size_m)
        self.sensor = builder.AddSystem(
            make_rgbd_sensor(self.scene_graph.world_frame_id(), RigidTransform(), camera))
        builder.Connect(self.scene_graph.get_query_output_port(),
                        self.sensor.query_object_input_port())
        builder.ExportInput(self.scene_graph.get_source_pose_port(self.source_id), "poses")
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._poses = FramePoseVector()
        self._sensor_context = self.sensor.GetMyContextFromRoot(self.context)

    def render(self, X_CT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._poses.clear()
        self._poses.set_value(self.frame_id, RigidTransform(np.asarray(X_CT, float)))
        self.diagram.get_input_port(0).FixValue(self.context, self._poses)
        rgba = np.array(self.sensor.color_image_output_port().Eval(self._sensor_context).data)
        depth = np.array(
            self.sensor.depth_image_32F_output_port().Eval(self._sensor_context).data)[..., 0]
        return rgba, depth


def add_rendered_detector(builder: DiagramBuilder, scene_graph: SceneGraph, plant, camera_body,
                          X_BC: np.ndarray, task, target):
    """The rendered camera of a ServoTask: renderer + RgbdSensor + MarkDetector, wired.

    Returns the MarkDetector (outputs uv, depth, visible, as CameraFeatureProjector's).
    """
    from diagrams.mark_detector import MarkDetector
    from vision.mark_detection import DetectorParams

    sensor = add_rendered_camera(builder, scene_graph, plant, camera_body, X_BC, task.camera,
                                 target, task.p_TM, task.target_size_m,
                                 task.faults.image_lighting_change)
    f = task.faults
    detector = builder.AddSystem(MarkDetector(
        task.camera, task.num_points, task.rate_hz, DetectorParams(mark_radius_m=MARK_RADIUS_M),
        f.image_noise_std, f.image_blur_px, f.pixel_noise_px, f.latency_frames, f.dropout,
        task.seed))
    builder.Connect(sensor.color_image_output_port(), detector.color_image_port)
    builder.Connect(sensor.depth_image_32F_output_port(), detector.depth_image_port)
    return detector
