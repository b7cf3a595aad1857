"""`run.py train`'s pipeline: teacher states, analytic labels, one fit per gain network.

`TrainConfig` is loaded from scenarios/training/*.yaml with pydrake's yaml_load_typed.
`train_pipeline` runs the teacher's seeded rollouts (experiments.training.patterns, on the
one executor; each task's states are written to out_dir/shards/ as it finishes, so a rerun
resumes), builds the labels (experiments.training.labels), fits the gain networks on the
executor (experiments.training.fit) and writes out_dir/{ann.pt, learning_curve.png,
train.json}.
"""

import contextlib
import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from common import seeds
from common.paths import PROJECT_ROOT
from common.seeds import SEED_LIMIT
from controllers.ann.inputs import image_inputs, joint_inputs, point_inputs, trans_inputs
from controllers.ann.network import ACTIVATIONS, CHAPTER_FORM, FORMS, GainNet, GainNetworks
from controllers.ann.teachers import TEACHER_NETS, check_teacher
from experiments.training.fit import (
    FitJob,
    read_progress,
    run_fit_job,
    task_folds,
    write_progress,
)
from experiments.training.labels import (
    TRANS_COLUMNS,
    XY_COLUMNS,
    image_gain_labels,
    joint_gain_labels,
    point_gain_labels,
)
from experiments.training.patterns import (
    StateJob,
    TaskRanges,
    code_version,
    config_as_dict,
    kinematics,
    run_jobs,
    run_state_job,
)
from models.kinematics import PumaKinematics
from simulation.scenario import Scenario, load_scenario

TRAINING_DIR = PROJECT_ROOT / "scenarios" / "training"
CHECKPOINT_NAME = "ann.pt"
# No `from __future__ import annotations` here: yaml_load_typed reads the dataclass field
# types, which must be types, not strings.


@dataclass
class NetworkParams:
    """Sizes and schedules of the gain networks (TrainConfig.networks)."""

    hidden: list[int] = field(default_factory=lambda: [128, 128])  # image (and trans) nets
    joint_hidden: list[int] = field(default_factory=lambda: [128, 128])  # the J_C^-1 net
    activation: str = "tanh"  # tanh | silu | gelu
    joint_samples: int = 200_000  # uniform postures in the joint box (cheap labels)
    joint_box_scale: float = 3.0  # box = posture range + this x displacement (around q*_case)
    joint_roll_analytic: bool = False  # joint net on q2..q5, q6 by wrist_roll_map (exact)
    state_jitter_px: float = 0.5  # pixel jitter of the augmented state copies
    augment: int = 2  # jittered copies of every recorded state
    dropout_fraction: float = 0.3  # image net: share of copies with 1-2 marks hidden
    epochs: int = 60
    joint_epochs: int = 40
    batch_size: int = 512
    lr: float = 3e-3
    lr_min: float = 1e-5


@dataclass
class OptimParams:
    val_fraction: float = 0.1  # of the tasks (the fold is the task's own seeded draw)
    dtype: str = "float32"  # float32 | float64


@dataclass
class TrainConfig:
    description: str = ""
    scenario: str = "case_study"  # base task; q*, target and start are drawn around it
    teacher: str = "rives"  # rives | ibvs | pbvs | ibvs2half | partitioned (not ann)
    form: str = "factored"  # factored (gain networks) | chapter (the chapter's one network)
    patterns: int = 400  # teacher rollouts (tasks)
    steps: int = 100  # frames per rollout
    ranges: TaskRanges = field(default_factory=TaskRanges)
    noise: float = 0.3  # DART: noise on the teacher's executed command, relative to ||qdot||
    noise_fraction: float = 0.5  # fraction of the teacher rollouts that get the noise
    networks: NetworkParams = field(default_factory=NetworkParams)
    optim: OptimParams = field(default_factory=OptimParams)
    seed: int = 0
    workers: int = 2
    out_dir: str = "out/train"


MAX_PATTERNS = 10**6  # bounds of the user-typed sizes
MAX_STEPS = 10_000
MAX_WORKERS = 256


def load_train_config(path: Path | str) -> TrainConfig:
    """Read and check a training config (yaml_load_typed); ValueError naming the file."""
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"training config {path} does not exist")
    try:
        cfg = yaml_load_typed(schema=TrainConfig, filename=str(path))
    except (RuntimeError, AssertionError, TypeError) as e:
        raise ValueError(f"training config {path}: does not match TrainConfig: {e}") from e
    check_config(cfg, str(path))
    return cfg


def check_config(cfg: TrainConfig, source: str) -> None:
    def req(cond: bool, key: str, msg: str) -> None:
        if not cond:
            raise ValueError(f"{source}: '{key}' {msg}")

    check_teacher(cfg.teacher, source)
    req(0 <= cfg.seed < SEED_LIMIT, "seed", f"must be in [0, 2^32), got {cfg.seed}")
    req(cfg.form in FORMS, "form", f"must be one of {list(FORMS)}, got {cfg.form!r}")
    req(2 <= cfg.patterns <= MAX_PATTERNS, "patterns",
        "must be in [2, 10^6] (train and validation tasks)")
    req(2 <= cfg.steps <= MAX_STEPS, "steps", f"must be in [2, {MAX_STEPS}]")
    req(1 <= cfg.workers <= MAX_WORKERS, "workers", f"must be in [1, {MAX_WORKERS}]")
    req(cfg.noise >= 0 and 0 <= cfg.noise_fraction <= 1, "noise/noise_fraction",
        "must be >= 0 / in [0, 1]")
    n = cfg.networks
    for key, widths in (("networks.hidden", n.hidden), ("networks.joint_hidden",
                                                         n.joint_hidden)):
        req(len(widths) >= 1 and all(h > 0 for h in widths), key, "must be positive widths")
    req(n.activation in ACTIVATIONS, "networks.activation",
        f"must be one of {list(ACTIVATIONS)}, got {n.activation!r}")
    req(n.joint_samples >= 1 and n.augment >= 0 and n.state_jitter_px >= 0,
        "networks.joint_samples/augment/state_jitter_px", "must be >= 1 / >= 0 / >= 0")
    req(0 <= n.dropout_fraction <= 1, "networks.dropout_fraction", "must be in [0, 1]")
    req(n.epochs >= 1 and n.joint_epochs >= 1 and n.batch_size >= 1 and n.lr > 0
        and n.lr_min >= 0, "networks", "epochs, joint_epochs, batch_size, lr must be > 0")
    o = cfg.optim
    req(0 < o.val_fraction < 1, "optim.val_fraction", "must be in (0, 1)")
    req(o.dtype in ("float32", "float64"), "optim.dtype", "must be float32 or float64")
    cfg.ranges.check(source)


def train_pipeline(cfg: TrainConfig, out_dir: Path, workers: int | None = None,
                   progress: bool = True) -> dict:
    """Teacher states, labels, fits; writes out_dir/{ann.pt, learning_curve.png, train.json}
    and the state shards out_dir/shards/. Returns the summary (also in train.json)."""
    from common.io import atomic_write_json
    from controllers.ann.checkpoint import save_checkpoint
    from experiments.report_ann import plot_learning_curves
    from experiments.training.shards import run_sharded

    check_config(cfg, "<config>")
    workers = cfg.workers if workers is None else workers
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    p = cfg.networks
    base = load_scenario(cfg.scenario)
    kin = kinematics()
    dtype = torch.float64 if cfg.optim.dtype == "float64" else torch.float32
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    n_noisy = int(round(cfg.noise_fraction * cfg.patterns)) if cfg.noise > 0 else 0
    jobs = [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, seeds.TRAIN_TEACHER_STREAM, i,
                     cfg.steps) for i in range(cfg.patterns - n_noisy)]
    jobs += [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, seeds.TRAIN_NOISY_STREAM, i,
                      cfg.steps, cfg.noise) for i in range(n_noisy)]
    res = run_sharded(run_state_job, jobs, out_dir / "shards", workers,
                      f"states ({cfg.teacher})", progress)
    S = {k: np.concatenate([r[k] for r in res]) for k in res[0] if k not in JOB_CPU_KEYS}
    state_cpu = [(r.get("cpu_pid", [os.getpid()])[0], r.get("cpu_s", [0.0])[0]) for r in res]
    gen_time = time.perf_counter() - t0
    rng = np.random.default_rng(seeds.augmentation(cfg.seed))
    cam = _camera_of(base, kin)
    fx, fy = cam.fx, cam.fy
    N = S["visible"].shape[1]
    period_s = 1.0 / base.camera.rate_hz
    val_state = task_folds(S["stream"], S["task"], cfg.optim.val_fraction, cfg.seed)
    # The states' depths S["Z"] are the ones the teacher received (the sensing path's,
    # faults.depth_error and sensing.depth included), so they are used as they are.

    def jitter(xy):
        return xy + rng.normal(0, p.state_jitter_px / fx, xy.shape)

    t1 = time.perf_counter()
    if progress:
        print(f"labels: {len(S['q'])} states ({time.perf_counter() - t0:.0f} s so far)",
              flush=True)
    fits: list[FitJob] = []
    ood: dict[str, list] = {}
    if cfg.form == CHAPTER_FORM:
        fits, ood = _chapter_fit(cfg, S)
    else:
        # --- joint: postures from the states (with jitter) and uniform in the joint box
        lo, hi = _joint_box(base, cfg.ranges, p.joint_box_scale, kin)
        q_box = rng.uniform(lo, hi, (p.joint_samples, 6))
        q_st = S["q"][::2] + rng.normal(0, 0.02, S["q"][::2].shape)
        qs = np.concatenate([q_box, q_st])
        if p.joint_roll_analytic:  # the label is J_C^-1 at q6 = 0 (wrist_roll_map does q6)
            qs[:, 5] = 0.0
        ctl = base.controller
        y = joint_gain_labels(kin, qs, float(ctl.sigma_threshold), float(ctl.max_damping))
        val = rng.uniform(size=len(qs)) < cfg.optim.val_fraction
        xq = joint_inputs(qs, p.joint_roll_analytic)
        net = GainNet(xq.shape[1], 6, 6, p.joint_hidden, p.activation)
        fits.append(FitJob("joint", net.config(), xq, y, val, p, p.joint_epochs, cfg.seed))
        ood["joint"] = _range(xq)
        maps = TEACHER_NETS[cfg.teacher]  # the inverse maps the teacher declares
        # --- image / xy: all recorded states + jittered copies, random drop-out of 1-2 marks
        xy = np.repeat(S["xy"], 1 + p.augment, axis=0)
        Z = np.repeat(S["Z"], 1 + p.augment, axis=0)
        vis = np.repeat(S["visible"], 1 + p.augment, axis=0)
        valr = np.repeat(val_state, 1 + p.augment)
        copy_idx = np.tile(np.arange(1 + p.augment), len(S["q"]))
        xy = np.where((copy_idx > 0)[:, None], jitter(xy), xy)
        drop = (rng.uniform(size=len(xy)) < p.dropout_fraction) & (copy_idx > 0)
        vis = vis.copy()
        for i in np.nonzero(drop)[0]:
            k = rng.integers(1, 3)
            vis[i, rng.choice(N, size=k, replace=False)] = False
        ok = vis.sum(1) >= 4
        xy, Z, vis, valr = xy[ok], Z[ok], vis[ok], valr[ok]
        x_img = image_inputs(xy.reshape(len(xy), N, 2), Z, vis)
        for name, cols, seed in (("image", None, 1), ("xy", XY_COLUMNS, 7)):
            if name not in maps:
                continue
            y_img = image_gain_labels(xy, Z, vis, fx, fy, cols)
            net = GainNet(x_img.shape[1], y_img.shape[1], 2 * N, p.hidden, p.activation)
            fits.append(FitJob(name, net.config(), x_img, y_img, valr, p, p.epochs,
                               cfg.seed + seed))
            ood[name] = _range(x_img)
        if "point" in maps:
            # point: 2 1/2-D's reference mark (the visible mark nearest the desired centroid)
            # of every state, with jittered copies
            from controllers.ibvs2half import reference_mark

            xyd = S["xy_desired"].reshape(-1, N, 2)
            ref = np.array([reference_mark(d, v) for d, v in zip(xyd, S["visible"],
                                                                  strict=True)])
            k = np.arange(len(ref))
            rep = np.repeat(k, 1 + p.augment)
            cidx = np.tile(np.arange(1 + p.augment), len(k))
            xr = S["xy"].reshape(-1, N, 2)[k, ref][rep]
            xr = np.where((cidx > 0)[:, None], jitter(xr), xr)
            x_p = point_inputs(xr, S["Z"][k, ref][rep])
            net = GainNet(3, 3, 3, p.hidden, p.activation)
            fits.append(FitJob("point", net.config(), x_p, point_gain_labels(x_p),
                               val_state[rep], p, p.epochs, cfg.seed + 9))
            ood["point"] = _range(x_p)
        if "trans" in maps:
            # trans: phase-2 states (all marks), jittered, and phase 1 for coverage around it
            m2 = np.all(S["visible"], axis=1) & (np.abs(S["phase"] - 2) < 0.5)
            m2 |= np.all(S["visible"], axis=1) & (S["phase"] < 1.5)
            idx = np.nonzero(m2)[0]
            rep = np.repeat(idx, 1 + p.augment)
            cidx = np.tile(np.arange(1 + p.augment), len(idx))
            xy_t = np.where((cidx > 0)[:, None], jitter(S["xy"][rep]), S["xy"][rep])
            Zt = S["Z"][rep]
            x_t = trans_inputs(xy_t, Zt)
            y_t = image_gain_labels(xy_t, Zt, np.ones((len(xy_t), N), bool), fx, fy,
                                    TRANS_COLUMNS)
            net = GainNet(x_t.shape[1], 3, 2 * N, p.hidden, p.activation)
            fits.append(FitJob("trans", net.config(), x_t, y_t, val_state[rep], p, p.epochs,
                               cfg.seed + 3))
            ood["trans"] = _range(x_t)
    label_time = time.perf_counter() - t1
    prog_dir = out_dir / "fit_progress"
    prog_dir.mkdir(exist_ok=True)
    for f in fits:
        f.dtype = cfg.optim.dtype
        f.progress_path = str(prog_dir / f.name)
        write_progress(f.progress_path, 0, f.epochs)
    with epoch_bar(fits, progress):
        results = run_jobs(fits, min(workers, len(fits)), "fit gain networks", False,
                           run_fit_job)
    model = GainNetworks({name: c for name, c, _, _ in results}, cfg.form).to(dtype)
    hists = {}
    for name, _, sd, hist in results:
        model.nets[name].load_state_dict(sd)
        hists[name] = hist
    model.eval()
    train_time = time.perf_counter() - t1
    # the state and the fit pools are distinct processes (a pool per run_jobs call)
    worker_cpu = _worker_cpu(state_cpu) + _worker_cpu([(h["cpu_pid"], h["cpu_time_s"])
                                                       for h in hists.values()])
    cpu_time = time.process_time() - cpu0 + worker_cpu
    load = list(os.getloadavg())
    metrics = {k: {kk: h[kk] for kk in ("best_epoch", "best_val", "n_train", "n_val",
                                         "val_rel_rmse")} for k, h in hists.items()}
    meta = {
        "num_points": int(N), "teacher": cfg.teacher,
        "teacher_params": dataclasses.asdict(getattr(base.controller, cfg.teacher)),
        "period_s": float(period_s), "ood_range": ood,
        "provenance": {
            "code_version": code_version(), "config": config_as_dict(cfg),
            "seed": int(cfg.seed), "scenario": cfg.scenario,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "torch": str(torch.__version__),
            "generation_time_s": gen_time, "train_time_s": train_time,
            "out_dir": str(out_dir), "n_states": int(len(S["q"])),
            "label_time_s": label_time, "workers": int(workers),
            "cpu_time_s": cpu_time, "load_average": load,
            "train_tasks": {"streams": [seeds.TRAIN_TEACHER_STREAM, seeds.TRAIN_NOISY_STREAM],
                            "counts": [cfg.patterns - n_noisy, n_noisy]},
        },
        "metrics": metrics,
    }
    path = save_checkpoint(out_dir / CHECKPOINT_NAME, model, meta)
    plot_learning_curves(hists, out_dir / "learning_curve.png")
    summary = {"teacher": cfg.teacher, "checkpoint": str(path), "tasks": cfg.patterns,
               "n_states": int(len(S["q"])), "nets": metrics, "workers": workers,
               "dtype": cfg.optim.dtype,
               "generation_time_s": gen_time, "train_time_s": train_time,
               "pipeline_time_s": gen_time + train_time,
               "total_time_s": time.perf_counter() - t0, "cpu_time_s": cpu_time,
               "load_average": load}
    atomic_write_json(out_dir / "train.json", summary)
    return summary


def _chapter_fit(cfg: TrainConfig, S: dict) -> tuple[list, dict]:
    """The chapter's one network (controllers.ann.chapter): the states with every mark
    visible, inputs (dq_prev, e, s, q), label the teacher's dq (Eq. 38 on z-scored units)."""
    from controllers.ann.chapter import chapter_inputs

    p = cfg.networks
    ok = np.all(S["visible"], axis=1)
    x = chapter_inputs(S["dq_prev"][ok], S["xy"][ok], S["xy_desired"][ok], S["q"][ok])
    y = S["dq"][ok][:, :, None]
    val = task_folds(S["stream"], S["task"], cfg.optim.val_fraction, cfg.seed)[ok]
    net = GainNet(x.shape[1], 6, 1, p.hidden, p.activation)
    return [FitJob("dq", net.config(), x, y, val, p, p.epochs, cfg.seed + 5)], {"dq": _range(x)}


JOB_CPU_KEYS = ("cpu_s", "cpu_pid")  # a state job's own CPU time, not a per-state column


def _worker_cpu(jobs: list[tuple[int, float]]) -> float:
    """CPU seconds of the worker processes, from each job's (pid, CPU time of its process so
    far): the largest report per process, summed over processes other than this one (a job
    run here is already in this process's time). Start-up and imports are included; what a
    worker does after its last job is not."""
    me, last = os.getpid(), {}
    for pid, c in jobs:
        if int(pid) != me:
            last[int(pid)] = max(last.get(int(pid), 0.0), float(c))
    return float(sum(last.values()))


@contextlib.contextmanager
def epoch_bar(fits: list, progress: bool):
    """A progress bar over the epochs of every fit, updated twice a second from the files
    the fit workers write after each epoch (experiments.training.fit.write_progress)."""
    import threading

    from tqdm import tqdm

    bar = tqdm(total=sum(f.epochs for f in fits), desc=f"fit {len(fits)} gain networks "
               f"({', '.join(f.name for f in fits)})", unit="epoch", disable=not progress,
               leave=False)
    stop = threading.Event()

    def poll():
        while True:
            done = sum(min(read_progress(f.progress_path), f.epochs) for f in fits)
            bar.update(done - bar.n)
            if stop.wait(0.5):
                return

    th = threading.Thread(target=poll, daemon=True)
    th.start()
    try:
        yield bar
    finally:
        stop.set()
        th.join()
        bar.close()


def _range(x: np.ndarray) -> list:
    """[min, max, mean, std] per input column (the checkpoint's ood_range of a network)."""
    std = x.std(0)
    return [x.min(0).tolist(), x.max(0).tolist(), x.mean(0).tolist(),
            np.where(std > 1e-8, std, 1.0).tolist()]


def _joint_box(base: Scenario, ranges: TaskRanges, scale: float,
               kin: PumaKinematics) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.asarray(base.task.desired_q, float)
    half = np.asarray(ranges.posture_range_rad) + scale * np.asarray(ranges.displacement_rad)
    lim = kin.joint_limits
    return np.maximum(q0 - half, lim[:, 0] + 0.05), np.minimum(q0 + half, lim[:, 1] - 0.05)


def _camera_of(base: Scenario, kin: PumaKinematics):
    from simulation.build import resolve_task

    return resolve_task(base, kin).camera
