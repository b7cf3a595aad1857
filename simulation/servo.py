"""The closed loop in one DiagramBuilder.

    plant state --> CameraFeatureProjector --> EpipolarEstimator --> VisualServoController
        ^                (uv, Z, visible)          (F, epipoles)          | qdot command
        |                   `--> [DepthSource (sensing.depth)] --> depth --^
        |                                                                  v
      plant <-- Saturation <-- InverseDynamicsController <-- [Integrator | qdot]  (q_d, v_d)

The EpipolarEstimator is in the diagram only when the law reads F
(`controllers.base.needs_fundamental`, e.g. RIVES); for a law that does not (IBVS), the
controller's fundamental and epipolar_status inputs are left unconnected (the law sees F = 0,
not valid) and nothing is estimated per frame. The estimator computes F when the controller
reads it, and the controller does not for a frame whose law says it does not
(`controllers.base.reads_fundamental`: RIVES's phase 3); F and its status are not logged
signals but computed from the logged frames after the run (simulation.simulate).

With task.camera_model == "rendered" the loop's features come from an RgbdSensor and a
MarkDetector instead (simulation.render_camera.add_rendered_detector, same output ports); the
projector then stays in the diagram, noise-free but with the same latency and dropout, as the
logged ground truth (uv_projected) and the source of the true depths (sensing.depth: true).

Likewise the CameraPoseError (ground truth) is there only for a law that reads it
(`controllers.base.needs_pose_error`, e.g. RIVES egt); otherwise the controller's
camera_pose_error input is unconnected (zeros) and the pose_error log is computed after the
run from the logged states (`ServoDiagram.camera_pose_errors`, the same numbers).

The target is kinematic geometry driven by a TrajectorySource; a static one is anchored
geometry and no system (the rendered camera's keeps TargetPose, given its constant pose).
The loop logs q, v, torques, features, controller diagnostics and the ground-truth camera
pose error through one logger per period (simulation.log_bundle), the frame's signals in the
plant-step logger when the frame times are its sample times: every system costs the
simulator something at every plant step, whatever its rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    FirstOrderLowPassFilter,
    Integrator,
    Multiplexer,
    Saturation,
    TrajectorySource,
    VectorLogSink,
)

from controllers.base import ServoLaw, needs_fundamental, needs_pose_error
from diagrams.depth_source import DepthSource
from diagrams.epipolar_estimator import EpipolarEstimator
from diagrams.feature_projector import CameraFeatureProjector
from diagrams.pose_error import CameraPoseError
from diagrams.servo_controller import VisualServoController
from diagrams.target_pose import (
    StaticTarget,
    TargetPose,
    pose_from_vector,
    target_pose_trajectory,
)
from models.kinematics import RevoluteChain
from models.puma560 import CAMERA_FRAME, EFFORT_LIMITS, add_puma560, camera_mount
from simulation.log_bundle import LogBundle
from simulation.task import ServoTask
from simulation.visualization import add_camera_frustum, add_desired_pose_marker, add_pedestal
from vision.transforms import camera_pose_error_unchecked

# Loggers sampled at the camera rate (simulation.simulate.collect_logs aligns them to frames).
# (depth_true, depth_status: logged only with a DepthSource in the diagram, i.e. not for the
# frame's own unchanged depths; F and its status are computed after the run, not logged)
FRAME_LOGGERS = ("uv", "visible", "command", "diagnostics", "memory", "pose_error", "depth",
                 "depth_true", "depth_status")


@dataclass
class ServoDiagram:
    """Handles to the built diagram's parts."""

    diagram: Diagram
    plant: MultibodyPlant
    model: object
    projector: CameraFeatureProjector
    estimator: EpipolarEstimator | None  # None when the law does not read F
    controller: VisualServoController
    target: TargetPose | StaticTarget
    integrator: Integrator
    loggers: dict[str, VectorLogSink] = field(default_factory=dict)  # one per log bundle
    log_bundles: tuple[LogBundle, ...] = ()  # what each logger records (signal names)
    visualizer: MeshcatVisualizer | None = None
    effort_limits: np.ndarray = field(default_factory=lambda: EFFORT_LIMITS.copy())
    frame_loggers: tuple[str, ...] = ()  # loggers sampled at the camera rate
    frame_period_s: float = 0.02
    detector: object | None = None  # the MarkDetector when task.camera_model == "rendered"
    renderer: object | None = None  # its RendererChoice (engine and why)
    depth_source: DepthSource | None = None
    pose_error: CameraPoseError | None = None  # None when the law does not read it
    camera_chain: RevoluteChain | None = None  # the plant's chain to the camera, with X_TCd:
    X_TCd: np.ndarray | None = None
    target_pose_constant: np.ndarray | None = None  # a static target's [p_WT, rpy_WT] (6,)

    def logged_port(self, name: str):
        """The output port whose values the log `name` records (e.g. "depth")."""
        for bundle in self.log_bundles:
            if name in bundle.ports:
                return bundle.ports[name]
        raise KeyError(f"no log named {name!r}")

    def camera_pose_errors(self, q: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
        """The ground-truth camera pose errors (K, 6) at joint positions q (K, 6) rad and
        target poses (K, 6) [p_WT m, rpy_WT rad]: what CameraPoseError computes (the same
        camera chain, the same TargetPose X_WT and error function)."""
        q = np.ascontiguousarray(q, dtype=float)
        out = np.zeros((len(q), 6))
        for k in range(len(q)):
            X_WC = self.camera_chain.pose(q[k])
            X_WT = pose_from_vector(target_pose[k]).GetAsMatrix4()
            out[k] = camera_pose_error_unchecked(X_WC, X_WT @ self.X_TCd)
        return out

    def set_initial_conditions(self, root_context, q0: np.ndarray) -> None:
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        self.plant.SetPositions(plant_context, self.model, q0)
        self.plant.SetVelocities(plant_context, self.model, np.zeros(6))
        self.integrator.set_integral_value(
            self.integrator.GetMyMutableContextFromRoot(root_context), q0
        )


# The frame's signals share the plant-step logger only in runs up to this long: the shared
# logger stores them at every plant step (m times over, ~60 floats more a step: 29 MB for
# 60 s), a logger of its own at the camera rate only.
SHARED_FRAME_LOG_MAX_S = 60.0


def frame_sample_stride(period_s: float, dt: float, duration_s: float) -> int | None:
    """m when every frame time k T (k up to the run's end, and one frame beyond) is exactly
    the plant-step logger's sample time (k m) dt, as Drake computes both (a periodic event's
    times are k x period), in a run of at most SHARED_FRAME_LOG_MAX_S; else None (e.g.
    T = 0.05 s: 3 x 0.05 != 150 x 0.001)."""
    m = round(period_s / dt)
    if m < 1 or abs(period_s / dt - m) > 1e-9 or duration_s > SHARED_FRAME_LOG_MAX_S:
        return None
    k = np.arange(int(np.ceil(duration_s / period_s)) + 2, dtype=float)
    return m if np.array_equal(k * period_s, (k * m) * dt) else None


def make_controller_plant(time_step: float) -> MultibodyPlant:
    """The arm alone, for InverseDynamicsController's model (no target, no geometry)."""
    plant = MultibodyPlant(time_step)
    add_puma560(plant)
    plant.Finalize()
    return plant


def add_arm(builder: DiagramBuilder, task: ServoTask):
    """The PUMA (with its camera frustum drawn) in a discrete MultibodyPlant + SceneGraph.

    Returns (plant, scene_graph, model, camera_body).
    """
    config = MultibodyPlantConfig(
        time_step=task.torque_control.plant_time_step_s, discrete_contact_approximation="sap",
        # Outputs computed from the current state: the camera and the state logger then see
        # the same posture at a frame time (sampled ports lag the state by one plant step).
        use_sampled_output_ports=False,
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    model = add_puma560(plant)
    camera_body = plant.GetBodyByName("link6", model)
    add_camera_frustum(plant, camera_body, camera_mount(), task.camera)
    plant.Finalize()
    if not np.allclose(plant.MakeActuationMatrix(), np.eye(6)):
        raise RuntimeError("actuators are not in joint order; the torque wiring assumes they are")
    return plant, scene_graph, model, camera_body


def add_joint_rate_control(
    builder: DiagramBuilder, plant: MultibodyPlant, model, task: ServoTask, command_port
):
    """Joint-rate command -> torques on the plant.

    The command is smoothed by a first-order filter (so the frame-to-frame steps of a held
    command do not kick the torques), integrated to q_d, and tracked with v_d by Drake's
    InverseDynamicsController (computed torque on a separate arm-only plant); the torques are
    clipped at the effort limits. Returns (integrator, idc, saturation).
    """
    smoother = builder.AddNamedSystem(
        "command_filter", FirstOrderLowPassFilter(task.torque_control.command_filter_s, 6)
    )
    builder.Connect(command_port, smoother.get_input_port())
    integrator = builder.AddNamedSystem("command_integrator", Integrator(6))
    builder.Connect(smoother.get_output_port(), integrator.get_input_port())
    mux = builder.AddNamedSystem("desired_state", Multiplexer([6, 6]))
    builder.Connect(integrator.get_output_port(), mux.get_input_port(0))
    builder.Connect(smoother.get_output_port(), mux.get_input_port(1))
    controller_plant = make_controller_plant(task.torque_control.plant_time_step_s)
    tc = task.torque_control
    kp, kd, ki = (np.full(6, g) for g in (tc.kp, tc.kd, tc.ki))
    idc = builder.AddNamedSystem(
        "inverse_dynamics_controller",
        InverseDynamicsController(controller_plant, kp, ki, kd, False),
    )
    builder.Connect(plant.get_state_output_port(model), idc.get_input_port_estimated_state())
    builder.Connect(mux.get_output_port(), idc.get_input_port_desired_state())
    effort = EFFORT_LIMITS * task.faults.torque_limit_scale
    saturation = builder.AddNamedSystem("effort_limits", Saturation(-effort, effort))
    builder.Connect(idc.get_output_port_control(), saturation.get_input_port())
    builder.Connect(saturation.get_output_port(), plant.get_actuation_input_port(model))
    return integrator, idc, saturation


def build_servo_diagram(
    task: ServoTask, law: ServoLaw, meshcat: Meshcat | None = None,
    epipolar: bool | None = None, pose_error: bool | None = None,
) -> ServoDiagram:
    """Wire the loop for `task` with controller `law` (any ServoLaw).

    epipolar: add the EpipolarEstimator (and log F and its status); None = when the law
    reads F (`needs_fundamental(law)`). True for a law that does not read F still changes
    nothing the law computes (it only makes F and its status available in the logs).
    pose_error: add the CameraPoseError; None = when the law reads it (`needs_pose_error`).
    """
    if epipolar is None:
        epipolar = needs_fundamental(law)
    with_pose_error = needs_pose_error(law) if pose_error is None else bool(pose_error)
    builder = DiagramBuilder()
    plant, scene_graph, model, camera_body = add_arm(builder, task)
    X_BC = camera_mount()
    # The camera pose at q (projector, pose error): the plant's chain to its camera frame.
    camera_chain = RevoluteChain.of_plant(plant, plant.GetFrameByName(CAMERA_FRAME, model))

    # Target: TrajectorySource -> TargetPose (X_WT and geometry poses). A static target's pose
    # is a constant (the same values as its trajectory's: a first-order hold through equal
    # samples): with the projected camera it is anchored geometry and no system at all (its
    # consumers take X_WT at construction); the rendered camera keeps TargetPose, given the
    # pose at construction, for the geometry it attaches to the target's frame. Either way
    # no source feeds it and the target_pose log is that constant, filled after the run.
    n = task.num_points
    rendered = task.camera_model == "rendered"  # then the rendered geometry is the one drawn
    traj = target_pose_trajectory(
        task.X_WT0, task.target.motion, task.duration_s, task.target.velocity_mps,
        task.target.radius_m, task.target.period_s,
    )
    static = task.target.motion == "static"
    pose0 = traj.value(0.0).reshape(-1)
    target_source = None
    if static and not rendered:
        target = StaticTarget(scene_graph, task.p_TM, task.target_size_m, pose0)
        static_X_WT = target.X_WT
    else:
        target = builder.AddSystem(TargetPose(scene_graph, task.p_TM, task.target_size_m,
                                              illustrate=not rendered,
                                              static_pose=pose0 if static else None))
        static_X_WT = None
        if not static:
            target_source = builder.AddNamedSystem("target_trajectory", TrajectorySource(traj))
            builder.Connect(target_source.get_output_port(), target.pose_vector_port)
        builder.Connect(target.geometry_pose_port,
                        scene_graph.get_source_pose_port(target.source_id))
    add_desired_pose_marker(target, scene_graph, task.X_TCd, task.camera)
    lowest = np.min((task.X_WT0[:3, :3] @ task.p_TM.T)[2]) + task.X_WT0[2, 3]
    add_pedestal(scene_graph, target.source_id, np.r_[task.X_WT0[:2, 3], lowest - 0.01])

    # Camera -> epipolar estimator -> controller.
    projector = builder.AddSystem(
        CameraFeatureProjector(
            task.camera, task.p_TM, camera_chain, task.rate_hz,
            # rendered: the projector is the ground truth, delivered as the detector's frames
            0.0 if rendered else task.faults.pixel_noise_px, task.faults.latency_frames,
            task.faults.dropout,
            task.seed, X_WT=static_X_WT,
        )
    )
    builder.Connect(plant.get_state_output_port(model), projector.robot_state_port)
    if static_X_WT is None:
        builder.Connect(target.X_WT_port, projector.target_pose_port)
    camera_out = projector  # the system whose uv / depth / visible the loop uses
    renderer = None
    if rendered:
        from simulation.render_camera import add_rendered_detector

        camera_out, renderer = add_rendered_detector(builder, scene_graph, plant, camera_body,
                                                     X_BC, task, target)
    # The desired features are a constant the estimator and the controller take at
    # construction (no source system). The controller runs a plant step after the camera's
    # sample and reads F then (the estimator computes it when read: not in a frame whose
    # law does not read it); a step boundary half a plant step after the sample (the
    # controller's no-op publish, or the DepthSource's update) is the instant the estimator
    # once sampled at: the simulator's steps, and with them the integration of the command
    # filter and integrator, are those of the stored reference trajectories.
    dt = task.torque_control.plant_time_step_s
    estimator = None
    if epipolar:
        estimator = builder.AddSystem(EpipolarEstimator(n, uv_desired=task.uv_desired))
        builder.Connect(camera_out.uv_port, estimator.uv_port)
        builder.Connect(camera_out.visible_port, estimator.visible_port)
        fundamental_port, epipolar_status_port = estimator.fundamental_port, estimator.status_port
    else:
        # The controller's fundamental and epipolar_status inputs stay unconnected: the law
        # sees F = 0, not valid (what the estimator reports when F is undefined).
        fundamental_port = epipolar_status_port = None
    # The depths the controller receives (sensing.depth and the depth fault), half a plant
    # step after the sample: true from the projector, measured from the detector. When they
    # are the frame's own unchanged (true or measured, no depth fault) the frame's depth
    # port feeds the controller directly (the same values, one Python event less a frame).
    frame_depth = camera_out if task.sensing.depth == "measured" else projector
    depth_config = task.depth_config()
    depth_source, depth_port, depth_status_port = None, frame_depth.depth_port, None
    if not depth_config.identity:
        depth_source = builder.AddSystem(DepthSource(depth_config, n, task.period_s,
                                                     offset_s=0.5 * dt))
        builder.Connect(camera_out.uv_port, depth_source.uv_port)
        builder.Connect(frame_depth.depth_port, depth_source.frame_depth_port)
        builder.Connect(camera_out.visible_port, depth_source.visible_port)
        depth_port, depth_status_port = depth_source.depth_port, depth_source.status_port

    # The ground-truth pose error, in the loop only for a law that reads it; otherwise its
    # log is computed after the run from the logged states (ServoDiagram.camera_pose_errors).
    pose_error = None
    if with_pose_error:
        pose_error = builder.AddSystem(
            CameraPoseError(camera_chain, task.X_TCd, task.period_s,
                            X_WT=static_X_WT)
        )
        builder.Connect(plant.get_state_output_port(model), pose_error.robot_state_port)
        if static_X_WT is None:
            builder.Connect(target.X_WT_port, pose_error.target_pose_port)
        pose_error_port = pose_error.error_port
    else:
        pose_error_port = None  # unconnected: the law sees zeros

    controller = builder.AddSystem(VisualServoController(
        law, n, offset_s=dt, boundary_offset_s=None if depth_source is not None else 0.5 * dt,
        uv_desired=task.uv_desired, defer_fundamental=estimator is not None))
    builder.Connect(camera_out.uv_port, controller.uv_port)
    builder.Connect(depth_port, controller.depth_port)
    builder.Connect(camera_out.visible_port, controller.visible_port)
    builder.Connect(plant.get_state_output_port(model), controller.robot_state_port)
    for source, port in ((fundamental_port, controller.fundamental_port),
                         (epipolar_status_port, controller.epipolar_status_port),
                         (pose_error_port, controller.pose_error_port)):
        if source is not None:  # (optional inputs: unconnected, the law sees zeros)
            builder.Connect(source, port)

    integrator, idc, saturation = add_joint_rate_control(
        builder, plant, model, task, controller.command_port
    )

    # Loggers: one per period (simulation.log_bundle), the signals multiplexed into it; the
    # frame's signals join the plant-step logger when every frame time k T is exactly one of
    # its sample times (then its sample at k T is the one a camera-rate logger takes: one
    # logger and one Multiplexer less, each of which the simulator pays at every step).
    T = task.period_s
    plant_rate, camera_rate = LogBundle("plant_step", dt), LogBundle("frame", T)
    state_every = (T / 4) / dt  # the state at T / 4: every few plant steps when it divides
    if abs(state_every - round(state_every)) < 1e-9:
        plant_rate.add("state", plant.get_state_output_port(model), round(state_every))
        log_bundles = [plant_rate, camera_rate]
    else:
        state_rate = LogBundle("state", T / 4)
        state_rate.add("state", plant.get_state_output_port(model))
        log_bundles = [state_rate, plant_rate, camera_rate]
    plant_rate.add("torque", saturation.get_output_port())
    plant_rate.add("torque_requested", idc.get_output_port_control())
    frame_every = frame_sample_stride(T, dt, task.duration_s)
    if frame_every is not None:
        log_bundles.remove(camera_rate)

        def frame_add(name: str, port) -> None:
            plant_rate.add(name, port, frame_every)
    else:
        frame_add = camera_rate.add
    frame_signals = {
        "uv": camera_out.uv_port, "visible": camera_out.visible_port,
        "command": controller.command_port, "diagnostics": controller.diagnostics_port,
        "memory": controller.memory_port, "depth": depth_port,  # (depth: what the law used)
    }
    if target_source is not None:  # (a static target's log is its constant pose)
        frame_signals["target_pose"] = target_source.get_output_port()
    if pose_error is not None:
        frame_signals["pose_error"] = pose_error.error_port
    if depth_source is not None:  # the truth beside it (else they are the frame's own)
        frame_signals["depth_true"] = projector.depth_port
        frame_signals["depth_status"] = depth_status_port
    # (F and its status are no logged signals: logging them would estimate F on every frame;
    # simulation.simulate.collect_logs computes them from the logged frames, the same numbers)
    frame_loggers = FRAME_LOGGERS
    if rendered:  # the analytic projection alongside the detections
        frame_signals.update(uv_projected=projector.uv_port,
                             visible_projected=projector.visible_port,
                             depth_detected=camera_out.depth_port,
                             depth_projected=projector.depth_port)
        frame_loggers += ("uv_projected", "visible_projected", "depth_detected",
                          "depth_projected")
    for name, port in frame_signals.items():
        frame_add(name, port)
    loggers = {bundle.name: bundle.build(builder) for bundle in log_bundles}

    visualizer = None
    if meshcat is not None:
        params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1.0 / 30.0)
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)

    diagram = builder.Build()
    diagram.set_name("puma560_visual_servo")
    return ServoDiagram(
        diagram=diagram, plant=plant, model=model, projector=projector, estimator=estimator,
        controller=controller, target=target, integrator=integrator, loggers=loggers,
        log_bundles=tuple(log_bundles), visualizer=visualizer,
        effort_limits=EFFORT_LIMITS * task.faults.torque_limit_scale,
        frame_loggers=frame_loggers, frame_period_s=task.period_s,
        target_pose_constant=pose0 if static else None,
        detector=camera_out if rendered else None, renderer=renderer,
        depth_source=depth_source, pose_error=pose_error,
        camera_chain=camera_chain, X_TCd=task.X_TCd,
    )
