"""From a `Scenario` to a resolved `ServoTask` and a servo law (the controller registry)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from common.paths import project_path
from controllers.base import ServoLaw
from controllers.gain_schedule import GainSchedule
from models.kinematics import PumaKinematics
from simulation.scenario import (
    CONTROLLERS,
    Scenario,
    ScenarioError,
    depth_source_unusable,
    true_camera,
)
from simulation.task import ServoTask, make_task
from vision.camera import PinholeCamera
from vision.transforms import invert_pose


def start_configuration(s: Scenario) -> np.ndarray:
    if s.task.initial_q:
        return np.asarray(s.task.initial_q, dtype=float)
    return np.asarray(s.task.desired_q, float) + np.asarray(s.task.initial_joint_offset, float)


def resolve_task(s: Scenario, kinematics: PumaKinematics | None = None) -> ServoTask:
    kin = kinematics or PumaKinematics()
    task = make_task(
        kin,
        true_camera(s),
        q_desired=np.asarray(s.task.desired_q, float),
        q0=start_configuration(s),
        target_xyz_in_camera=np.asarray(s.task.target_xyz_in_camera, float),
        target_rpy_in_camera=np.deg2rad(s.task.target_rpy_deg_in_camera),
        target=copy.deepcopy(s.target),
        faults=copy.deepcopy(s.faults),
        torque_control=copy.deepcopy(s.torque_control),
        rate_hz=s.camera.rate_hz,
        duration_s=s.duration_s,
        camera_model=s.camera.model,
        camera_renderer=s.camera.renderer,
        camera_look=s.camera.look,
        converge_px=s.converge_px,
        divergence_frames=s.divergence_frames,
        seed=s.seed,
        sensing=copy.deepcopy(s.sensing),
    )
    task.controller_camera = controller_camera(s, task)
    return task


def controller_camera(s: Scenario, task: ServoTask) -> PinholeCamera:
    """The intrinsics the controller believes: the truth with the scenario's error applied
    (the task's, if resolve_task has set them)."""
    if task.controller_camera is not None:
        return task.controller_camera
    cam = task.camera
    if s.controller.intrinsics == "calibrated":
        from simulation.calibration import calibrated_camera

        cam = calibrated_camera(s)
    return cam.with_intrinsics_error(np.asarray(s.faults.intrinsics_error, float))


def gain_schedule(s: Scenario) -> GainSchedule:
    """controller.gain_schedule and controller.adaptive as a GainSchedule (a constant one
    leaves each law its own gain)."""
    a = s.controller.adaptive
    return GainSchedule(s.controller.gain_schedule, lambda_0=a.lambda_0,
                        lambda_inf=a.lambda_inf, lambda_prime_0=a.lambda_prime_0)


def make_law(s: Scenario, task: ServoTask, kinematics: PumaKinematics | None = None) -> ServoLaw:
    """The controller registry: scenario.controller.name -> a ServoLaw."""
    kin = kinematics or PumaKinematics()
    cam = controller_camera(s, task)
    ctl = s.controller
    common = dict(
        camera=cam, kinematics=kin, Z_desired=task.Z_desired, period_s=task.period_s,
        sigma_threshold=ctl.sigma_threshold, max_damping=ctl.max_damping,
    )
    if ctl.name == "ibvs":
        from controllers.ibvs import IbvsLaw

        p = ctl.ibvs
        return IbvsLaw(gain=p.gain, depth_policy=p.depth_policy,
                       secondary_gain=p.secondary_gain, feedforward=p.feedforward,
                       gain_schedule=gain_schedule(s), **common)
    if ctl.name == "rives":
        from controllers.rives import RivesLaw

        p = ctl.rives
        return RivesLaw(gain=p.gain, variant=p.variant, switch_threshold=p.switch_threshold,
                        translation_gain=p.translation_gain, final_px=p.final_px,
                        gain_schedule=gain_schedule(s), **common)
    schedule = gain_schedule(s)
    if ctl.name == "pbvs":
        from controllers.pbvs import PbvsLaw, desired_pose_from_image

        p = ctl.pbvs
        # The desired pose: the truth for the ground-truth variant, else taught by showing
        # (PnP on the desired image with the controller's intrinsics).
        X_CdT = invert_pose(task.X_TCd) if p.pose == "ground_truth" else desired_pose_from_image(
            task.p_TM, task.uv_desired, cam, p.max_rms_px)
        return PbvsLaw(p_TM=task.p_TM, X_CdT=X_CdT, gain=p.gain, pose=p.pose,
                       max_rms_px=p.max_rms_px, gain_schedule=schedule, **common)
    if ctl.name == "ibvs2half":
        from controllers.ibvs2half import Ibvs2HalfLaw

        if s.sensing.depth == "estimated":
            # Its error log(Z / Z*) needs Z* from the source Z comes from: the desired image's
            # depths estimated with the controller's intrinsics (taught by showing), so the
            # estimate's scale bias under an intrinsics error cancels in the ratio.
            from controllers.pbvs import desired_pose_from_image
            from vision.pose_estimation import mark_depths

            X_CdT = desired_pose_from_image(task.p_TM, task.uv_desired, cam,
                                            s.sensing.pose_max_rms_px)
            common["Z_desired"] = mark_depths(X_CdT, task.p_TM)
        return Ibvs2HalfLaw(gain=ctl.ibvs2half.gain, gain_schedule=schedule, **common)
    if ctl.name == "partitioned":
        from controllers.partitioned import PartitionedLaw

        p = ctl.partitioned
        return PartitionedLaw(gain=p.gain, rotation_gain=p.rotation_gain,
                              translation_gain=p.translation_gain, gain_schedule=schedule,
                              **common)
    if ctl.name == "ann":
        from controllers.ann.checkpoint import load_checkpoint
        from controllers.ann.law import AnnLaw
        from controllers.ann.teachers import TEACHERS

        path = project_path(ctl.ann.checkpoint)
        name = load_checkpoint(path, num_points=task.num_points)[1]["teacher"]
        reason = depth_source_unusable(name, s.sensing.depth)
        if reason is not None:
            raise ScenarioError(f"{path}: 'sensing.depth' {reason} (the network's teacher)",
                                "sensing.depth", reason)
        teacher = None
        # The analytic teacher: for on_out_of_distribution "teacher" (the law of those frames),
        # and for PBVS, 2 1/2-D and partitioned teachers, whose own twist the network runs.
        if ctl.ann.on_out_of_distribution == "teacher" or name not in ("ibvs", "rives"):
            teacher = make_law(dataclasses.replace(
                s, controller=dataclasses.replace(ctl, name=name)), task, kin)
        return AnnLaw.from_checkpoint(path, camera=cam, kinematics=kin, period_s=task.period_s,
                                      num_points=task.num_points,
                                      ood_margin=ctl.ann.ood_margin,
                                      scenario_params={t: dataclasses.asdict(getattr(ctl, t))
                                                       for t in TEACHERS},
                                      on_out_of_distribution=ctl.ann.on_out_of_distribution,
                                      teacher_law=teacher, newton_steps=ctl.ann.newton_steps)
    raise ValueError(f"controller.name {ctl.name!r}: expected one of {CONTROLLERS}")
