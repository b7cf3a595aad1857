"""Training patterns for the neural visual servo (chapter Fig. 6).

A *pattern* is one control step of a teacher law (rives or ibvs) run in the kinematic fast
path (`simulation.kinematic_loop.rollout`, the same kinematics, projection, F estimation and
law code as the Drake loop): the inputs the network will see at that step and the teacher's
joint change dq_k = qdot_k T (rad).

Tasks are drawn around the case study (scenarios/case_study.yaml): the desired posture q*,
the target's pose in the desired camera frame and the start displacement q0 - q* are sampled
uniformly in configurable ranges, from a seed per task, so a dataset does not depend on the
number of worker processes.

The network's input layout is `controllers.ann.inputs`.
"""


import dataclasses
import json
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.paths import PROJECT_ROOT
from controllers.ann.inputs import EPS_ERROR
from controllers.base import DIAG_INDEX, Command, Fault, Observation, ServoLaw, with_features
from experiments.sampling import LIMIT_MARGIN_RAD, TaskRanges, draw_task_values
from models.kinematics import PumaKinematics
from simulation.scenario import Scenario, load_scenario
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
) -> tuple[ServoTask, dict]:
    """A random task around `base`: q*, target pose in the desired camera, start q0.

    The displacement q0 - q* is U(-1, 1) * displacement_rad * displacement_scale per joint.
    Tasks whose desired or start view does not show all marks, or whose postures leave the
    joint limits, are re-drawn (from the same generator, so the result is seeded).
    """
    from simulation.build import resolve_task

    bt = base.task
    for _ in range(max_tries):
        d = draw_task_values(bt, ranges, rng)
        q_des, xyz, rpy, u = d.q_desired, d.target_xyz, d.target_rpy_deg, d.unit
        q0 = q_des + d.displacement(ranges, displacement_scale)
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

    if teacher not in ("ibvs", "rives"):
        raise ValueError(f"teacher {teacher!r}: expected rives or ibvs")
    s = dataclasses.replace(base, controller=dataclasses.replace(base.controller, name=teacher))
    return make_law(s, task, kinematics)


# ----------------------------------------------------------------------------- recording
RECORD_FIELDS = ("dq_prev", "s", "s_desired", "q", "dq", "err_px", "frame", "all_visible",
                 "G", "has_G")
JACOBIAN_FIELDS = ("G", "has_G")  # only present when the teacher's local map is recorded
FD_STEP = 1e-4  # normalized-coordinate step of the teacher's finite-difference Jacobian (~0.08 px)


def teacher_jacobian(law: ServoLaw, obs: Observation, memory: np.ndarray, camera,
                     period_s: float, h: float = FD_STEP) -> np.ndarray | None:
    """G = d(dq)/ds (6, 2N): the teacher's local map from the normalized features s to its joint
    change dq = qdot T (rad), by central differences of step h with the law memory frozen
    (2 x 2N extra law calls; forward differences are not accurate enough in RIVES's epipolar
    phases, whose command is strongly curved at the 0.1 px scale).

    Each perturbed frame re-estimates F (vision.epipolar_estimate.estimate_epipolar) as the
    loop would; depths, q and qdot_prev are kept. Returns None when a perturbed call changes
    the law's phase or fault flags (the map is not differentiable there) or is not finite.
    """
    base = law.command(obs, memory).diagnostics
    keys = (DIAG_INDEX["phase"], DIAG_INDEX["faults"])
    s0 = camera.to_normalized(obs.uv).reshape(-1)
    G = np.zeros((6, len(s0)))
    for j in range(len(s0)):
        dqs = []
        for sign in (1.0, -1.0):
            s = s0.copy()
            s[j] += sign * h
            uv = camera.to_pixels(s.reshape(-1, 2))
            c = law.command(with_features(obs, uv), memory)
            if any(c.diagnostics[i] != base[i] for i in keys):
                return None
            dqs.append(c.qdot * period_s)
        G[:, j] = (dqs[0] - dqs[1]) / (2.0 * h)
    return G if np.all(np.isfinite(G)) else None


def consistent_gain(G: np.ndarray, e: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The gain matrix closest to G (B, 6, 2N) in the Frobenius norm that maps e (B, 2N) to dq
    (B, 6) exactly: G + (dq - G e) e^T / ||e||^2 (the target of the structured form's M).

    For a law linear in e at fixed state (IBVS) G is already consistent; in RIVES's epipolar
    phases the local map and the secant differ, and this keeps the two losses compatible.
    """
    n2 = np.maximum(np.sum(e * e, axis=1), EPS_ERROR**2)
    r = dq - np.einsum("bij,bj->bi", G, e)
    return G + r[:, :, None] * e[:, None, :] / n2[:, None, None]


class FrameRecorder:
    """on_frame callback for `rollout`: records network inputs and the teacher's dq_k.

    If `teacher` is None the law in the loop is the teacher and its own command is the label.
    Otherwise (DAgger) the loop runs another law and `teacher` is evaluated at every visited
    state with its own memory.

    jacobian_every > 0 also records, every that many frames, the teacher's local map
    G = d(dq)/ds (`teacher_jacobian`, flattened row-major to 6 * 2N; `has_G` marks the rows
    that carry one). `jacobian_law` is the teacher when it is the law in the loop.
    """

    def __init__(self, camera, period_s: float, teacher: ServoLaw | None = None,
                 jacobian_every: int = 0, jacobian_law: ServoLaw | None = None) -> None:
        self.camera = camera
        self.T = period_s
        self.teacher = teacher
        self.memory = teacher.initial_memory() if teacher is not None else None
        self.jacobian_every = int(jacobian_every)
        self.jac_law = teacher if teacher is not None else jacobian_law
        if self.jacobian_every > 0 and self.jac_law is None:
            raise ValueError("FrameRecorder: jacobian_every > 0 needs the teacher law")
        self.jac_memory = self.jac_law.initial_memory() if self.jac_law is not None else None
        self.rows: dict[str, list] = {k: [] for k in RECORD_FIELDS}

    def __call__(self, k: int, obs: Observation, cmd) -> None:
        mem_before = self.memory if self.teacher is not None else self.jac_memory
        if isinstance(cmd, PerturbedCommand):
            label = cmd.clean
        elif self.teacher is not None:
            label = self.teacher.command(obs, self.memory)
            self.memory = label.memory
        else:
            label = cmd
        if self.teacher is None and self.jac_law is not None:
            self.jac_memory = label.memory
        faults = Fault(int(label.diagnostics[DIAG_INDEX["faults"]]))
        if faults & (Fault.TARGET_LOST | Fault.NONFINITE):
            return
        G = None
        if self.jacobian_every > 0 and k % self.jacobian_every == 0 and np.all(obs.visible):
            G = teacher_jacobian(self.jac_law, obs, mem_before, self.camera, self.T)
        r = self.rows
        n2 = 2 * obs.num_points
        r["G"].append(np.zeros(6 * n2) if G is None else G.reshape(-1))
        r["has_G"].append(G is not None)
        r["dq_prev"].append(obs.qdot_prev * self.T)
        r["s"].append(self.camera.to_normalized(obs.uv).reshape(-1))
        r["s_desired"].append(self.camera.to_normalized(obs.uv_desired).reshape(-1))
        r["q"].append(obs.q.copy())
        r["dq"].append(label.qdot * self.T)
        r["err_px"].append(obs.feature_error_px())
        r["frame"].append(k)
        r["all_visible"].append(bool(np.all(obs.visible)))

    def arrays(self, n_points: int) -> dict[str, np.ndarray]:
        shapes = {"dq_prev": (0, 6), "s": (0, 2 * n_points), "s_desired": (0, 2 * n_points),
                  "q": (0, 6), "dq": (0, 6), "G": (0, 12 * n_points)}
        out = {}
        for k, v in self.rows.items():
            if k in JACOBIAN_FIELDS and self.jacobian_every <= 0:
                continue  # no teacher maps recorded: keep datasets small
            out[k] = np.array(v) if v else np.zeros(shapes.get(k, (0,)))
        return out


@dataclass
class PerturbedCommand(Command):
    """A command whose executed qdot carries injected noise; `clean` is the law's own."""

    clean: Command | None = None


class PerturbedLaw:
    """The teacher with seeded noise injected into the executed command (DART, Laskey et al.
    2017): the label stays the teacher's clean command, the arm visits nearby states and error
    directions the noise-free rollout never shows (a task's IBVS error direction is nearly
    constant, so without it the 6 x 2N gain of the structured form is barely identifiable).

    noise: std of the joint-rate noise relative to ||qdot|| (isotropic in joint space).
    """

    def __init__(self, law: ServoLaw, noise: float, rng: np.random.Generator) -> None:
        self.law, self.noise, self.rng = law, float(noise), rng
        self.name, self.period_s = law.name, law.period_s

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
@dataclass
class RolloutJob:
    """One seeded rollout: task `index` of stream `stream` under `seed`.

    policy: "teacher" (label = the teacher's own command) or "network" (DAgger: the network
    `net_state` drives, the teacher labels).
    """

    base: Scenario
    teacher: str
    ranges: TaskRanges
    seed: int
    stream: int
    index: int
    steps: int
    displacement_scale: float = 1.0
    policy: str = "teacher"
    net_state: dict | None = None
    noise: float = 0.0  # DART noise on the teacher's executed command (relative)
    jacobian_every: int = 0  # record the teacher's G = d(dq)/ds every this many frames


_WORKER_KIN: PumaKinematics | None = None


def _kinematics() -> PumaKinematics:
    global _WORKER_KIN
    if _WORKER_KIN is None:
        _WORKER_KIN = PumaKinematics()
    return _WORKER_KIN


SEED_LIMIT = 2**32  # seeds, streams and task indices are single 32-bit words (task_rng)


def task_rng(seed: int, stream: int, index: int) -> np.random.Generator:
    """The generator of task `index` in `stream` (streams keep train/DAgger/eval disjoint).

    Each of seed, stream and index must be in [0, 2^32): numpy's SeedSequence splits a larger
    integer into several 32-bit words and pads short entropy with zeros, so (a + 2^32 b, s, 0)
    would draw exactly the task (a, b, s) of another stream."""
    for name, v in (("seed", seed), ("stream", stream), ("task index", index)):
        if not 0 <= int(v) < SEED_LIMIT:
            raise ValueError(f"task {name} must be in [0, 2^32), got {v}")
    return np.random.default_rng([int(seed), int(stream), int(index)])


def run_job(job: RolloutJob) -> dict:
    """Run one rollout job and return its recorded arrays and the task's description."""
    from simulation.kinematic_loop import rollout

    kin = _kinematics()
    task, info = sample_task(job.base, job.ranges, task_rng(job.seed, job.stream, job.index), kin,
                             job.displacement_scale)
    teacher = make_teacher(job.base, job.teacher, task, kin)
    if job.policy == "teacher":
        law, rec = teacher, FrameRecorder(task.camera, task.period_s,
                                          jacobian_every=job.jacobian_every, jacobian_law=teacher)
        if job.noise > 0.0:
            law = PerturbedLaw(teacher, job.noise, task_rng(job.seed, job.stream + 50_000,
                                                             job.index))
    elif job.policy == "network":
        from controllers.ann.checkpoint import model_from_state
        from controllers.ann.controller import AnnLaw

        model, meta = model_from_state(job.net_state)
        law = AnnLaw(model, meta, camera=task.camera, kinematics=kin, period_s=task.period_s,
                     num_points=task.num_points, num_threads=1)
        rec = FrameRecorder(task.camera, task.period_s, teacher=teacher,
                            jacobian_every=job.jacobian_every)
    else:
        raise ValueError(f"policy {job.policy!r}: expected teacher or network")
    r = rollout(task, law, kin, steps=job.steps, on_frame=rec)
    out = rec.arrays(task.num_points)
    out["status"] = r.status
    out.update({k: np.asarray(v) for k, v in info.items()})
    return out


def run_jobs(jobs: list, workers: int, desc: str, progress: bool = True,
             fn: Callable = run_job) -> list:
    """Run fn(job) for every job on `workers` processes, results in job order.

    On the one executor (experiments.parallel: local pool, this process, or Ray); the results
    do not depend on the number of workers since every job carries its own seed.
    """
    from experiments import parallel

    outs = parallel.run_ordered(fn, jobs, workers=max(1, workers), desc=desc, unit="task",
                                progress=progress)
    return parallel.raise_on_error(outs, desc)


def collect(results: list[dict], jobs: list[RolloutJob], round_index: int) -> dict[str, np.ndarray]:
    """Concatenate job results into one pattern table (per-pattern and per-task arrays)."""
    keys = ["dq_prev", "s", "s_desired", "q", "dq", "err_px", "frame", "all_visible", "task"]
    if results and all("G" in r for r in results):
        keys += list(JACOBIAN_FIELDS)
    rows = {k: [] for k in keys}
    tasks = {k: [] for k in ("q_desired", "q0", "target_xyz", "target_rpy_deg")}
    status = []
    for res, job in zip(results, jobs, strict=True):
        n = len(res["dq"])
        for k in rows:
            if k == "task":
                rows[k].append(np.full(n, job.index, dtype=np.int64))
            else:
                rows[k].append(res[k])
        for k in tasks:
            tasks[k].append(res[k])
        status.append(res["status"])
    data = {k: np.concatenate(v) if v else np.zeros(0) for k, v in rows.items()}
    data["round"] = np.full(len(data["dq"]), round_index, dtype=np.int64)
    data["stream"] = np.full(len(data["dq"]), jobs[0].stream if jobs else 0, dtype=np.int64)
    for k, v in tasks.items():
        data[f"task_{k}"] = np.array(v)
    data["task_status"] = np.array(status)
    data["task_index"] = np.array([j.index for j in jobs], dtype=np.int64)
    return data


def generate_patterns(
    base: Scenario,
    teacher: str,
    ranges: TaskRanges,
    n_tasks: int,
    steps: int,
    seed: int,
    workers: int = 1,
    stream: int = 0,
    policy: str = "teacher",
    net_state: dict | None = None,
    round_index: int = 0,
    progress: bool = True,
    noise: float = 0.0,
    jacobian_every: int = 0,
    shard_dir: Path | str | None = None,
) -> dict[str, np.ndarray]:
    """Teacher (or DAgger) rollouts on `n_tasks` seeded tasks; the pattern table.

    With shard_dir, each task's patterns are written there as it finishes and reused by a
    later call with the same job (experiments.training.shards): generation resumes."""
    jobs = [RolloutJob(base, teacher, ranges, seed, stream, i, steps, 1.0, policy, net_state,
                       noise, jacobian_every) for i in range(n_tasks)]
    what = f", DAgger round {round_index}" if policy != "teacher" else ""
    desc = f"patterns ({teacher}{what})"
    if shard_dir is not None:
        from experiments.training.shards import run_sharded

        return collect(run_sharded(run_job, jobs, shard_dir, workers, desc, progress), jobs,
                       round_index)
    return collect(run_jobs(jobs, workers, desc, progress), jobs, round_index)


def concat_tables(tables: list[dict]) -> dict[str, np.ndarray]:
    """Stack pattern tables (per-pattern keys only; per-task keys are kept from all).

    The teacher-map columns (G, has_G) are kept if any table has them; the rows of the tables
    without them get G = 0, has_G = False.
    """
    out = {}
    for k in tables[0]:
        if k not in JACOBIAN_FIELDS:
            out[k] = np.concatenate([t[k] for t in tables])
    with_g = [t for t in tables if "G" in t]
    if with_g:
        width = with_g[0]["G"].shape[1]
        out["G"] = np.concatenate([t["G"] if "G" in t else np.zeros((len(t["dq"]), width))
                                   for t in tables])
        out["has_G"] = np.concatenate([t["has_G"] if "has_G" in t
                                       else np.zeros(len(t["dq"]), bool) for t in tables])
    return out


# ----------------------------------------------------------------------------- provenance / io
def config_as_dict(cfg) -> dict:
    """A training config (a dataclass) as plain JSON/torch-safe values."""
    return _plain(dataclasses.asdict(cfg))


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def code_version() -> str:
    """`git describe --always --dirty` of the project, or the package version."""
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=PROJECT_ROOT,
                           capture_output=True, text=True, timeout=5, check=False)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        from importlib.metadata import version

        return f"puma-ibvs {version('puma-ibvs')}"
    except Exception:  # noqa: BLE001
        return "unknown"


def save_dataset(path: Path | str, table: dict[str, np.ndarray], provenance: dict) -> Path:
    """Write the pattern table and its provenance (JSON string) atomically as .npz."""
    from common.io import atomic_savez, to_jsonable

    return atomic_savez(path, provenance=np.array(json.dumps(to_jsonable(provenance))), **table)


def load_dataset(path: Path | str) -> tuple[dict[str, np.ndarray], dict]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            table = {k: z[k] for k in z.files if k != "provenance"}
            prov = json.loads(str(z["provenance"])) if "provenance" in z.files else {}
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"dataset {path}: cannot read it ({e})") from e
    return table, prov


def default_base_scenario(name: str = "case_study") -> Scenario:
    return load_scenario(name)


def timed(fn: Callable, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0
