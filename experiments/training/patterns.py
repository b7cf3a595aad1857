"""The teacher's rollouts for the neural servo (chapter Fig. 6): tasks, teachers, states.

A teacher law (any of controllers.ann.teachers.TEACHERS) runs in the kinematic fast path
(`simulation.kinematic_loop.rollout`, the same kinematics, projection, F estimation and law
code as the Drake loop) on seeded tasks; `record_states` keeps, per frame, the state the
gain networks' inputs are built from (q, normalized marks, depths, visibility, Fn, phase) and
the teacher's joint change dq_k = qdot_k T (rad). `FrameRecorder` labels another law's
frames with the teacher's command (the evaluation's label error).

Tasks are drawn around the case study (scenarios/case_study.yaml): the desired posture q*,
the target's pose in the desired camera frame and the start displacement q0 - q* are sampled
uniformly in configurable ranges, from a seed per task (common.seeds.task), so the states do
not depend on the number of worker processes.
"""


import dataclasses
import os
import subprocess
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common import seeds
from common.io import to_plain
from common.paths import PROJECT_ROOT
from common.seeds import SEED_LIMIT  # seeds, streams and task indices: one 32-bit word each
from controllers.ann.teachers import check_teacher
from controllers.base import (
    DIAG_INDEX,
    Command,
    Fault,
    Observation,
    ServoLaw,
    faults_of,
    needs_fundamental,
)
from controllers.epipolar_task import normalized_fundamental
from experiments.sampling import LIMIT_MARGIN_RAD, TaskRanges, draw_task_values
from models.kinematics import PumaKinematics
from simulation.scenario import Scenario
from simulation.task import ServoTask
from vision.marks import observe_marks


# ----------------------------------------------------------------------------- task sampling
def sample_task(
    base: Scenario,
    ranges: TaskRanges,
    rng: np.random.Generator,
    kinematics: PumaKinematics,
    displacement_scale: float = 1.0,
    max_tries: int = 200,
    optical_turn_deg: tuple[float, float] | None = None,
) -> tuple[ServoTask, dict]:
    """A random task around `base`: q*, target pose in the desired camera, start q0.

    The displacement q0 - q* is U(-1, 1) * displacement_rad * displacement_scale per joint;
    with optical_turn_deg = (lo, hi), q6's (the tool axis, which the optical axis is parallel
    to, 3 cm off it) is instead +-U(lo, hi) deg: a start turned about the optical axis.
    Tasks whose desired or start view does not show all marks, or whose postures leave the
    joint limits, are re-drawn (from the same generator, so the result is seeded).
    """
    from simulation.build import resolve_task

    bt = base.task
    for _ in range(max_tries):
        d = draw_task_values(bt, ranges, rng)
        q_des, xyz, rpy, u = d.q_desired, d.target_xyz, d.target_rpy_deg, d.unit
        q0 = q_des + d.displacement(ranges, displacement_scale)
        if optical_turn_deg is not None:
            turn = np.deg2rad(rng.uniform(*optical_turn_deg)) * rng.choice((-1.0, 1.0))
            q0[5] = q_des[5] + turn
        margin = LIMIT_MARGIN_RAD
        if not (kinematics.within_limits(q_des, margin) and kinematics.within_limits(q0, margin)):
            continue
        s = dataclasses.replace(base, task=dataclasses.replace(
            bt, desired_q=q_des.tolist(), target_xyz_in_camera=xyz.tolist(),
            target_rpy_deg_in_camera=rpy.tolist(), initial_q=q0.tolist()))
        try:
            task = resolve_task(s, kinematics)
        except ValueError:
            continue
        _, _, vis0 = observe_marks(task.camera, kinematics.X_WC(q0), task.X_WT0, task.p_TM)
        if not np.all(vis0):
            continue
        return task, {"q_desired": q_des, "q0": q0, "target_xyz": xyz, "target_rpy_deg": rpy,
                      "displacement_unit": u, "displacement_scale": float(displacement_scale)}
    raise RuntimeError(f"could not draw a valid task in {max_tries} tries (ranges too wide?)")


def make_teacher(base: Scenario, teacher: str, task: ServoTask,
                 kinematics: PumaKinematics) -> ServoLaw:
    """The teacher law exactly as `run.py` would build it (simulation.build.make_law)."""
    from simulation.build import make_law

    check_teacher(teacher, "make_teacher")
    s = dataclasses.replace(base, controller=dataclasses.replace(base.controller, name=teacher))
    return make_law(s, task, kinematics)


# ----------------------------------------------------------------------------- recording
RECORD_FIELDS = ("dq", "frame")


class FrameRecorder:
    """on_frame callback for `rollout` of another law: `teacher` (run with its own memory) labels
    every visited frame with its joint change dq_k = qdot_k T (rad); frames on which the
    teacher has lost the target or is not finite are skipped."""

    def __init__(self, period_s: float, teacher: ServoLaw) -> None:
        self.T = period_s
        self.teacher = teacher
        self.memory = teacher.initial_memory()
        self.rows: dict[str, list] = {k: [] for k in RECORD_FIELDS}

    def __call__(self, k: int, obs: Observation, cmd) -> None:
        label = self.teacher.command(obs, self.memory)
        self.memory = label.memory
        faults = faults_of(label.diagnostics)
        if faults & (Fault.TARGET_LOST | Fault.NONFINITE):
            return
        self.rows["dq"].append(label.qdot * self.T)
        self.rows["frame"].append(k)

    def arrays(self) -> dict[str, np.ndarray]:
        """dq (K, 6) rad and frame (K,) of the labelled frames."""
        return {"dq": np.array(self.rows["dq"]).reshape(-1, 6),
                "frame": np.array(self.rows["frame"], dtype=np.int64)}


@dataclass
class PerturbedCommand(Command):
    """A command whose executed qdot carries injected noise; `clean` is the law's own."""

    clean: Command | None = None


class PerturbedLaw:
    """The teacher with seeded noise injected into the executed command (DART, Laskey et al.
    2017): the label stays the teacher's clean command, the arm visits nearby states and error
    directions the noise-free rollout never shows (a task's IBVS error direction is nearly
    constant).

    noise: std of the joint-rate noise relative to ||qdot|| (isotropic in joint space).
    """

    def __init__(self, law: ServoLaw, noise: float, rng: np.random.Generator) -> None:
        self.law, self.noise, self.rng = law, float(noise), rng
        self.name, self.period_s = law.name, law.period_s
        self.needs_fundamental = needs_fundamental(law)

    def memory_size(self) -> int:
        return self.law.memory_size()

    def initial_memory(self) -> np.ndarray:
        return self.law.initial_memory()

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        cmd = self.law.command(obs, memory)
        kick = self.rng.normal(0.0, 1.0, 6) * self.noise * np.linalg.norm(cmd.qdot) / np.sqrt(6)
        return PerturbedCommand(qdot=cmd.qdot + kick, memory=cmd.memory,
                                diagnostics=cmd.diagnostics, clean=cmd)


# ----------------------------------------------------------------------------- jobs
_WORKER_KIN: PumaKinematics | None = None


def kinematics() -> PumaKinematics:
    """This process's PumaKinematics (built once per worker process)."""
    global _WORKER_KIN
    if _WORKER_KIN is None:
        _WORKER_KIN = PumaKinematics()
    return _WORKER_KIN


def task_rng(seed: int, stream: int, index: int) -> np.random.Generator:
    """The generator of task `index` in `stream` (common.seeds: the streams keep training and
    evaluation tasks disjoint).

    Each of seed, stream and index must be in [0, 2^32): numpy's SeedSequence splits a larger
    integer into several 32-bit words and pads short entropy with zeros, so (a + 2^32 b, s, 0)
    would draw exactly the task (a, b, s) of another stream."""
    for name, v in (("seed", seed), ("stream", stream), ("task index", index)):
        if not 0 <= int(v) < SEED_LIMIT:
            raise ValueError(f"task {name} must be in [0, 2^32), got {v}")
    return np.random.default_rng(seeds.task(seed, stream, index))


def record_states(task, law: ServoLaw, kin: PumaKinematics, steps: int,
                  skip_epipolar: bool) -> dict[str, np.ndarray]:
    """The teacher's rollout of `task`; per frame: q (6,), xy and xy_desired (2N,) normalized,
    Z (N,) m, visible (N,), Fn (9,) and has_Fn (the law's normalized F,
    controllers.epipolar_task), phase, dq (6,) rad (the law's own, noise-free command times
    T), dq_prev (6,) rad (the previous executed command times T, DART noise included),
    frame."""
    from simulation.kinematic_loop import rollout

    camera = task.camera
    rows: dict[str, list] = {k: [] for k in ("q", "xy", "xy_desired", "Z", "visible", "Fn",
                                             "has_Fn", "phase", "dq", "dq_prev", "frame")}
    T = task.period_s

    def on_frame(k, obs, cmd):
        c = getattr(cmd, "clean", None) or cmd
        m = np.asarray(obs.visible, bool)
        Fn = None
        if not skip_epipolar:
            Fn, _ = normalized_fundamental(obs.F, obs.epipolar_valid, obs.uv, obs.uv_desired,
                                           m, camera)
        rows["q"].append(obs.q.copy())
        rows["xy"].append(camera.to_normalized(obs.uv).reshape(-1))
        rows["xy_desired"].append(camera.to_normalized(obs.uv_desired).reshape(-1))
        rows["dq_prev"].append(obs.qdot_prev * T)  # the executed previous change (rad)
        rows["Z"].append(np.asarray(obs.Z, float).copy())
        rows["visible"].append(m.copy())
        rows["Fn"].append(np.zeros(9) if Fn is None else Fn.reshape(-1))
        rows["has_Fn"].append(Fn is not None)
        rows["phase"].append(c.diagnostics[DIAG_INDEX["phase"]])
        rows["dq"].append(c.qdot * T)
        rows["frame"].append(k)

    # A law that never reads F (all but RIVES): skipping its estimate saves ~40 % of a
    # rollout's time.
    rollout(task, law, kin, steps=steps, on_frame=on_frame, epipolar=not skip_epipolar)
    return {k: np.array(v) for k, v in rows.items()}


@dataclass
class StateJob:
    """One seeded teacher rollout: task `index` of stream `stream` under `seed`, with DART
    noise `noise` on the executed command (0: none)."""

    base: Scenario
    teacher: str
    ranges: TaskRanges
    seed: int
    stream: int
    index: int
    steps: int
    noise: float = 0.0


def run_state_job(job: StateJob) -> dict[str, np.ndarray]:
    """record_states of one job, plus per-frame task and stream columns, and cpu_s (1,): the
    CPU time (s) its worker process cpu_pid (1,) has used so far, start-up included."""
    import time

    kin = kinematics()
    task, _ = sample_task(job.base, job.ranges, task_rng(job.seed, job.stream, job.index), kin)
    law = make_teacher(job.base, job.teacher, task, kin)
    skip_epipolar = not needs_fundamental(law)
    if job.noise > 0:
        law = PerturbedLaw(law, job.noise,
                           np.random.default_rng(seeds.dart_noise(job.seed, job.stream,
                                                                  job.index)))
    out = record_states(task, law, kin, job.steps, skip_epipolar)
    out["task"] = np.full(len(out["q"]), job.index, np.int64)
    out["stream"] = np.full(len(out["q"]), job.stream, np.int64)
    out["cpu_s"] = np.array([time.process_time()])
    out["cpu_pid"] = np.array([os.getpid()])
    return out


def run_jobs(jobs: list, workers: int, desc: str, progress: bool,
             fn: Callable) -> list:
    """Run fn(job) for every job on `workers` processes, results in job order.

    On the one executor (experiments.parallel: local pool, this process, or Ray); the results
    do not depend on the number of workers since every job carries its own seed.
    """
    from experiments import parallel

    outs = parallel.run_ordered(fn, jobs, workers=max(1, workers), desc=desc, unit="task",
                                progress=progress)
    return parallel.raise_on_error(outs, desc)


# ----------------------------------------------------------------------------- provenance
def config_as_dict(cfg) -> dict:
    """A training config (a dataclass) as plain JSON/torch-safe values."""
    return to_plain(dataclasses.asdict(cfg))


def code_version() -> str:
    """`git describe --always --dirty` of the project, or the package version."""
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=PROJECT_ROOT,
                           capture_output=True, text=True, timeout=5)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        from importlib.metadata import version

        return f"puma-ibvs {version('puma-ibvs')}"
    except Exception:  # noqa: BLE001
        return "unknown"
