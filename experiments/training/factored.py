"""Training the factored neural servo (controllers.ann.factored): analytic gain labels, teacher
states, and one fit per gain network.

Every label is an analytic function of its network's own input (the teacher's DLS inverse of
J_C(q), the pinv of the interaction matrix of the visible marks, RIVES's translational and
epipolar pseudo-inverses), so no DAgger is needed: the samples are states visited by the
teacher's rollouts (with jittered copies) and cheap uniform postures in the joint box.
"""

import copy
import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from controllers.ann.factored import (
    FactoredModel,
    GainNet,
    epi_inputs,
    epipolar_rows,
    image_inputs,
    joint_inputs,
    trans_inputs,
)
from controllers.base import (
    DIAG_INDEX,
)
from controllers.epipolar_task import normalized_fundamental
from models.kinematics import PumaKinematics, damped_pinv, dls_damping


# ----------------------------------------------------------------------------- labels
def image_gain_labels(xy: np.ndarray, Z: np.ndarray, visible: np.ndarray, fx: float,
                      fy: float, translation_only: bool = False) -> np.ndarray:
    """pinv(L_px) diag(fx, fy, ...) (B, 6 or 3, 2N): IBVS's map from the normalized error of
    the visible marks to the camera twist (L_px = the pixel interaction matrix at depths Z);
    translation_only: pinv of its translational block L_v (RIVES phase 2). Hidden marks get
    zero rows in L, hence zero columns in the result, set as exact zeros (the SVD leaves
    rounding-level values there that differ between CPUs)."""
    xy = np.asarray(xy, float).reshape(len(xy), -1, 2)
    B, N = xy.shape[:2]
    m = np.asarray(visible, bool).reshape(B, N)
    Zs = np.where(m, np.asarray(Z, float).reshape(B, N), 1.0)
    x, y, iz = xy[..., 0], xy[..., 1], 1.0 / Zs
    zero = np.zeros_like(x)
    ru = np.stack([-iz, zero, x * iz, x * y, -(1.0 + x * x), y], -1)
    rv = np.stack([zero, -iz, y * iz, 1.0 + y * y, -x * y, -x], -1)
    D = np.tile([fx, fy], N)
    L = np.stack([ru, rv], -2).reshape(B, 2 * N, 6) * D[None, :, None]
    cols = np.repeat(m, 2, axis=1)
    L = L * cols[:, :, None]
    if translation_only:
        L = L[:, :, :3]
    return np.linalg.pinv(L) * D[None, None, :] * cols[:, None, :]


def epi_gain_labels(Fn: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """pinv(L_e) (B, 3, N): RIVES's map from the epipolar errors to phi1 = L_e^+ e."""
    return np.linalg.pinv(epipolar_rows(Fn, xy)[1])


def joint_gain_labels(kin: PumaKinematics, q: np.ndarray, sigma_threshold: float,
                      max_damping: float) -> np.ndarray:
    """The teacher's DLS inverse of J_C(q) (B, 6, 6) (controllers.joint_mapping)."""
    out = np.empty((len(q), 6, 6))
    for i, qi in enumerate(np.asarray(q, float)):
        J = kin.J_C(qi)
        s = np.linalg.svd(J, compute_uv=False)
        out[i] = damped_pinv(J, dls_damping(float(s[-1]), sigma_threshold, max_damping))
    return out


# ----------------------------------------------------------------------------- training
@dataclass
class FactoredParams:
    """Sizes and schedules of the factored form (TrainConfig.factored)."""

    hidden: list[int] = field(default_factory=lambda: [128, 128])
    joint_hidden: list[int] = field(default_factory=lambda: [128, 128])
    activation: str = "tanh"
    joint_samples: int = 200_000  # uniform postures in the joint box (cheap labels)
    joint_box_scale: float = 3.0  # box = posture range + this x displacement (around q*_case)
    state_jitter_px: float = 0.5  # pixel jitter of the augmented state copies
    augment: int = 2  # jittered copies of every recorded state
    dropout_fraction: float = 0.3  # image net: share of samples with 1-2 marks hidden
    learn_epipolar: bool = False  # RIVES: also learn L_e^+ (the `epi` net; see docs/ann.md)
    fn_jitter: float = 0.0  # epi net: noise on the unit-norm Fn of the augmented copies
    epochs: int = 60
    joint_epochs: int = 40
    batch_size: int = 512
    lr: float = 3e-3
    lr_min: float = 1e-5


def record_states(task, law, kin, steps: int, camera, skip_epipolar: bool):
    """Teacher rollout; per-frame states: q, uv, Z, visible, F, epipolar_valid, phase, dq."""
    from simulation.kinematic_loop import rollout

    rows: dict[str, list] = {k: [] for k in ("q", "xy", "Z", "visible", "Fn", "has_Fn",
                                             "phase", "dq", "frame")}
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
        rows["Z"].append(np.asarray(obs.Z, float).copy())
        rows["visible"].append(m.copy())
        rows["Fn"].append(np.zeros(9) if Fn is None else Fn.reshape(-1))
        rows["has_Fn"].append(Fn is not None)
        rows["phase"].append(c.diagnostics[DIAG_INDEX["phase"]])
        rows["dq"].append(c.qdot * T)
        rows["frame"].append(k)

    # IBVS never reads F: skipping its estimate saves ~40 % of a rollout's time.
    rollout(task, law, kin, steps=steps, on_frame=on_frame, epipolar=not skip_epipolar)
    return {k: np.array(v) for k, v in rows.items()}


@dataclass
class StateJob:
    base: object
    teacher: str
    ranges: object
    seed: int
    stream: int
    index: int
    steps: int
    noise: float = 0.0


def run_state_job(job: StateJob) -> dict:
    from experiments.training.patterns import (
        PerturbedLaw,
        _kinematics,
        make_teacher,
        sample_task,
        task_rng,
    )

    kin = _kinematics()
    task, info = sample_task(job.base, job.ranges, task_rng(job.seed, job.stream, job.index),
                             kin)
    law = make_teacher(job.base, job.teacher, task, kin)
    if job.noise > 0:
        law = PerturbedLaw(law, job.noise, task_rng(job.seed, job.stream + 50_000, job.index))
    out = record_states(task, law, kin, job.steps, task.camera, job.teacher == "ibvs")
    out["task"] = np.full(len(out["q"]), job.index, np.int64)
    out["stream"] = np.full(len(out["q"]), job.stream, np.int64)
    return out


def task_folds(stream: np.ndarray, task: np.ndarray, val_fraction: float,
               seed: int) -> np.ndarray:
    """Validation mask: task (stream, index) is in the validation fold iff its own seeded
    draw is below val_fraction. The fold is a property of the task, so a task keeps its fold
    in every round and in every data set it appears in."""
    keys = np.unique(np.stack([stream, task], 1), axis=0)
    val = {(int(s), int(t)) for s, t in keys
           if np.random.default_rng([int(seed), 77, int(s), int(t)]).uniform() < val_fraction}
    return np.array([(int(s), int(t)) in val for s, t in zip(stream, task, strict=True)],
                    dtype=bool)


def fit_gain(net: GainNet, x: np.ndarray, y: np.ndarray, val: np.ndarray, p: FactoredParams,
             epochs: int, seed: int, label: str, threads: int = 2,
             weight: np.ndarray | None = None) -> dict:
    """Adam + cosine decay on the normalized MSE of the gain entries; best val epoch kept."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    net.fit_normalization(x[~val], y[~val])
    dt = net.in_mean.dtype
    mean = 0.0 if net.odd_inputs else net.out_mean
    with torch.no_grad():
        zt = net.zscore(torch.as_tensor(x[~val], dtype=dt))
        yt = (torch.as_tensor(y[~val].reshape(int((~val).sum()), -1), dtype=dt) - mean) \
            / net.out_scale
        zv = net.zscore(torch.as_tensor(x[val], dtype=dt))
        yv = (torch.as_tensor(y[val].reshape(int(val.sum()), -1), dtype=dt) - mean) \
            / net.out_scale
    opt = torch.optim.Adam(net.parameters(), lr=p.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=p.lr_min)
    gen = torch.Generator().manual_seed(seed)
    n = len(yt)
    best = (float("inf"), None, -1)
    hist = {"train": [], "val": []}
    for epoch in range(epochs):
        net.train()
        perm = torch.randperm(n, generator=gen)
        tot = 0.0
        for i in range(0, n, p.batch_size):
            idx = perm[i:i + p.batch_size]
            loss = torch.mean((net.normalized(zt[idx]) - yt[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            v = float(torch.mean((net.normalized(zv) - yv) ** 2)) if len(yv) else tot / n
        hist["train"].append(tot / n)
        hist["val"].append(v)
        if v < best[0]:
            best = (v, copy.deepcopy(net.state_dict()), epoch)
    net.load_state_dict(best[1])
    net.eval()
    with torch.no_grad():
        pv = net(torch.as_tensor(x[val], dtype=dt)).numpy()
    rel = float(np.sqrt(np.mean((pv - y[val]) ** 2) / np.mean(y[val] ** 2))) if val.any() else 0
    hist.update(best_epoch=best[2], best_val=best[0], n_train=int(n), n_val=int(val.sum()),
                val_rel_rmse=rel, label=label)
    return hist


@dataclass
class FitJob:
    """One gain network to fit (picklable: run on a worker process, one torch thread)."""

    name: str
    config: dict
    x: np.ndarray
    y: np.ndarray
    val: np.ndarray
    params: FactoredParams
    epochs: int
    seed: int
    dtype: str = "float32"


def run_fit_job(job: FitJob) -> tuple[str, dict, dict, dict]:
    dtype = torch.float64 if job.dtype == "float64" else torch.float32
    torch.manual_seed(job.seed)  # the initial weights too (a worker's RNG is not seeded)
    net = GainNet(**job.config).to(dtype)
    hist = fit_gain(net, job.x, job.y, job.val, job.params, job.epochs, job.seed, job.name,
                    threads=1)
    return job.name, job.config, {k: v.detach().clone() for k, v in net.state_dict().items()}, hist


def _joint_box(base, ranges, scale: float, kin: PumaKinematics) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.asarray(base.task.desired_q, float)
    half = np.asarray(ranges.posture_range_rad) + scale * np.asarray(ranges.displacement_rad)
    lim = kin.joint_limits
    return np.maximum(q0 - half, lim[:, 0] + 0.05), np.minimum(q0 + half, lim[:, 1] - 0.05)


def train_factored(cfg, out_dir: Path, workers: int, progress: bool = True) -> dict:
    """Generate teacher states, fit the gain networks, write out_dir/ann_factored.pt.

    Returns the summary entry of the form (as train_pipeline's summary["forms"][form]).
    """
    from controllers.ann.checkpoint import save_factored_checkpoint
    from experiments.training.patterns import _kinematics, code_version, config_as_dict, run_jobs
    from simulation.scenario import load_scenario

    p: FactoredParams = cfg.factored
    base = load_scenario(cfg.scenario)
    kin = _kinematics()
    dtype = torch.float64 if cfg.optim.dtype == "float64" else torch.float32
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    n_noisy = int(round(cfg.noise_fraction * cfg.patterns)) if cfg.noise > 0 else 0
    jobs = [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, 0, i, cfg.steps)
            for i in range(cfg.patterns - n_noisy)]
    jobs += [StateJob(base, cfg.teacher, cfg.ranges, cfg.seed, 1, i, cfg.steps, cfg.noise)
             for i in range(n_noisy)]
    res = run_jobs(jobs, workers, f"states ({cfg.teacher})", progress, run_state_job)
    S = {k: np.concatenate([r[k] for r in res]) for k in res[0]}
    gen_time = time.perf_counter() - t0
    rng = np.random.default_rng([cfg.seed, 4242])
    cam = _camera_of(base)
    fx, fy = cam.fx, cam.fy
    N = S["visible"].shape[1]
    period_s = 1.0 / base.camera.rate_hz
    val_state = task_folds(S["stream"], S["task"], cfg.optim.val_fraction, cfg.seed)

    def jitter(xy):
        return xy + rng.normal(0, p.state_jitter_px / fx, xy.shape)

    t1 = time.perf_counter()
    nets: dict[str, GainNet] = {}
    hists: dict[str, dict] = {}
    fits: list[FitJob] = []
    ood: dict[str, list] = {}
    # --- joint: postures from the states (with jitter) and uniform in the joint box
    lo, hi = _joint_box(base, cfg.ranges, p.joint_box_scale, kin)
    q_box = rng.uniform(lo, hi, (p.joint_samples, 6))
    q_st = S["q"][::2] + rng.normal(0, 0.02, S["q"][::2].shape)
    qs = np.concatenate([q_box, q_st])
    law_ibvs = make_law_params(base)
    y = joint_gain_labels(kin, qs, law_ibvs["sigma_threshold"], law_ibvs["max_damping"])
    val = rng.uniform(size=len(qs)) < cfg.optim.val_fraction
    xq = joint_inputs(qs)
    net = GainNet(xq.shape[1], 6, 6, p.joint_hidden, p.activation)
    fits.append(FitJob("joint", net.config(), xq, y, val, p, p.joint_epochs, cfg.seed))
    ood["joint"] = _range(xq)
    # --- image: all recorded states + jittered copies, random drop-out of 1-2 marks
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
    x_img = image_inputs(xy.reshape(len(xy), N, 2), cfg_depth(base) * Z, vis)
    y_img = image_gain_labels(xy, cfg_depth(base) * Z, vis, fx, fy)
    net = GainNet(x_img.shape[1], 6, 2 * N, p.hidden, p.activation)
    fits.append(FitJob("image", net.config(), x_img, y_img, valr, p, p.epochs, cfg.seed + 1))
    ood["image"] = _range(x_img)
    if cfg.teacher == "rives" and p.learn_epipolar:
        full = np.all(S["visible"], axis=1) & S["has_Fn"].astype(bool) & (S["phase"] < 2.5)
        idx = np.nonzero(full)[0]
        rep = np.repeat(idx, 1 + p.augment)
        cidx = np.tile(np.arange(1 + p.augment), len(idx))
        xy_e = np.where((cidx > 0)[:, None], jitter(S["xy"][rep]), S["xy"][rep])
        Fn = S["Fn"][rep].copy()
        # F jitter: a small random perturbation, renormalized (the label is exact for any Fn)
        Fn = np.where((cidx > 0)[:, None], Fn + rng.normal(0, p.fn_jitter, Fn.shape), Fn)
        Fn /= np.linalg.norm(Fn, axis=1, keepdims=True)
        sign = np.where(rng.uniform(size=len(Fn)) < 0.5, -1.0, 1.0)
        Fn *= sign[:, None]
        vr = val_state[rep]
        x_e = epi_inputs(Fn, xy_e)
        y_e = epi_gain_labels(Fn, xy_e)
        net = GainNet(x_e.shape[1], 3, N, p.hidden, p.activation, odd_inputs=list(range(9)))
        fits.append(FitJob("epi", net.config(), x_e, y_e, vr, p, p.epochs, cfg.seed + 2))
        ood["epi"] = _range(x_e)
    if cfg.teacher == "rives":
        # trans: phase-2 states (all marks), jittered
        m2 = np.all(S["visible"], axis=1) & (np.abs(S["phase"] - 2) < 0.5)
        m2 |= np.all(S["visible"], axis=1) & (S["phase"] < 1.5)  # coverage around phase 2
        idx = np.nonzero(m2)[0]
        rep = np.repeat(idx, 1 + p.augment)
        cidx = np.tile(np.arange(1 + p.augment), len(idx))
        xy_t = np.where((cidx > 0)[:, None], jitter(S["xy"][rep]), S["xy"][rep])
        Zt = cfg_depth(base) * S["Z"][rep]
        x_t = trans_inputs(xy_t, Zt)
        y_t = image_gain_labels(xy_t, Zt, np.ones((len(xy_t), N), bool), fx, fy, True)
        net = GainNet(x_t.shape[1], 3, 2 * N, p.hidden, p.activation)
        fits.append(FitJob("trans", net.config(), x_t, y_t, val_state[rep], p, p.epochs,
                           cfg.seed + 3))
        ood["trans"] = _range(x_t)
    label_time = time.perf_counter() - t1
    dt_name = "float64" if dtype == torch.float64 else "float32"
    for f in fits:
        f.dtype = dt_name
    results = run_jobs(fits, min(workers, len(fits)), "fit gain networks", progress,
                       run_fit_job)
    for name, cfg_net, sd, hist in results:
        net = GainNet(**cfg_net).to(dtype)
        net.load_state_dict(sd)
        nets[name], hists[name] = net, hist
    train_time = time.perf_counter() - t1
    cpu_time = _cpu_seconds() - cpu0
    model = FactoredModel({k: n.config() for k, n in nets.items()}).to(dtype)
    for k, n in nets.items():
        model.nets[k].load_state_dict(n.state_dict())
    model.eval()
    teacher_params = dataclasses.asdict(getattr(base.controller, cfg.teacher))
    meta = {
        "input_layout": [["factored", 0]],
        "num_points": int(N), "teacher": cfg.teacher, "teacher_params": teacher_params,
        "period_s": float(period_s), "ood_range": ood,
        "provenance": {
            "code_version": code_version(), "config": config_as_dict(cfg),
            "seed": int(cfg.seed), "scenario": cfg.scenario,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "torch": str(torch.__version__),
            "generation_time_s": gen_time, "train_time_s": train_time,
            "out_dir": str(out_dir), "n_states": int(len(S["q"])),
            "label_time_s": label_time, "workers": int(workers),
            "cpu_time_s": cpu_time, "load_average": list(os.getloadavg()),
            "train_tasks": {"streams": [0, 1], "counts": [cfg.patterns - n_noisy, n_noisy]},
        },
        "metrics": {k: {kk: h[kk] for kk in ("best_epoch", "best_val", "n_train", "n_val",
                                              "val_rel_rmse")} for k, h in hists.items()},
    }
    path = save_factored_checkpoint(Path(out_dir) / "ann_factored.pt", model, meta)
    return {"checkpoint": str(path), "layout": meta["input_layout"], "n_in": 0,
            "generation_time_s": gen_time, "dagger_generation_time_s": 0.0,
            "train_time_s": train_time, "pipeline_time_s": gen_time + train_time,
            "n_patterns": int(len(S["q"])), "histories": hists,
            "rounds": [{"best_epoch": hists["image"]["best_epoch"],
                        "best_val": hists["image"]["best_val"],
                        "n_train": hists["image"]["n_train"], "n_val": hists["image"]["n_val"],
                        "val_dq_rmse_rad": float("nan"), "train_dq_rmse_rad": float("nan")}],
            "nets": meta["metrics"], "cpu_time_s": cpu_time,
            "load_average": list(os.getloadavg())}


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its reaped children (the worker pools)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _range(x: np.ndarray) -> list:
    std = x.std(0)
    return [x.min(0).tolist(), x.max(0).tolist(), x.mean(0).tolist(),
            np.where(std > 1e-8, std, 1.0).tolist()]


def _camera_of(base):
    from simulation.build import resolve_task

    return resolve_task(base, PumaKinematics()).camera


def cfg_depth(base) -> float:
    """The teacher's depth scale (1 + faults.depth_error of the training scenario)."""
    return 1.0 + float(base.faults.depth_error)


def make_law_params(base) -> dict:
    """The teacher's DLS parameters, as simulation.build.make_law passes them."""
    return {"sigma_threshold": float(base.controller.sigma_threshold),
            "max_damping": float(base.controller.max_damping)}
