"""Training the neural servo: teacher patterns, back-propagation on Eq. 38, DAgger rounds.

`TrainConfig` is loaded from scenarios/training/*.yaml with pydrake's yaml_load_typed.
`train_pipeline` generates the teacher's patterns, trains each output form (direct and
structured, side by side), runs DAgger rounds (Ross, Gordon & Bagnell 2011: the network drives,
the teacher labels the states it visits, the union is retrained), and writes one checkpoint
per form, the dataset, a learning curve and train.json.
"""


import copy
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from common.paths import PROJECT_ROOT
from controllers.ann.checkpoint import save_checkpoint, state_for_workers
from controllers.ann.inputs import DEFAULT_LAYOUTS, EPS_ERROR, build_inputs, make_layout
from controllers.ann.network import FORMS, AnnNetwork
from experiments.training.factored import FactoredParams
from experiments.training.patterns import (
    TaskRanges,
    code_version,
    concat_tables,
    config_as_dict,
    consistent_gain,
    generate_patterns,
    save_dataset,
)
from simulation.scenario import Scenario, load_scenario

TRAINING_DIR = PROJECT_ROOT / "scenarios" / "training"
TRAIN_FORMS = (*FORMS, "factored")  # factored: controllers.ann.factored (no DAgger)
EVAL_STREAM = 1000  # experiments.compare's held-out tasks; training never uses it


@dataclass
class NetworkParams:
    hidden: list[int] = field(default_factory=lambda: [128, 128])  # the chapter: 2 hidden
    activation: str = "tanh"  # tanh | sigmoid | relu | gelu | silu
    direct_layout: list[str] = field(default_factory=lambda: list(DEFAULT_LAYOUTS["direct"]))
    structured_layout: list[str] = field(
        default_factory=lambda: list(DEFAULT_LAYOUTS["structured"]))


@dataclass
class OptimParams:
    epochs: int = 150  # first fit on the teacher's patterns
    dagger_epochs: int = 60  # each retrain after a DAgger round (warm start)
    batch_size: int = 512
    lr: float = 2e-3
    lr_min: float = 2e-5
    dagger_lr: float = 0.0  # initial learning rate of the DAgger refits (0: same as lr)
    weight_decay: float = 0.0
    patience: int = 25  # early stopping on the validation loss (epochs)
    val_fraction: float = 0.1  # of the tasks (the split is by task, seeded)
    threads: int = 2  # torch.set_num_threads
    dtype: str = "float32"  # float32 | float64


@dataclass
class TrainConfig:
    description: str = ""
    scenario: str = "case_study"  # base task; q*, target and start are drawn around it
    teacher: str = "rives"  # rives | ibvs
    patterns: int = 400  # teacher rollouts (tasks)
    steps: int = 100  # frames per rollout
    ranges: TaskRanges = field(default_factory=TaskRanges)
    noise: float = 0.3  # DART: noise on the teacher's executed command, relative to ||qdot||
    noise_fraction: float = 0.5  # fraction of the teacher rollouts that get the noise
    # Jacobian distillation (Sobolev training, Czarnecki et al. 2017), structured form only:
    # loss = MSE(dq) + jacobian_weight * MSE(M - M*) / mean(M*^2), with M* the teacher's local
    # map G = d(dq)/ds (finite differences, every `jacobian_every` frames) made consistent
    # with M* e = dq (patterns.consistent_gain). 0 = off (dq only).
    jacobian_weight: float = 0.0
    jacobian_every: int = 8
    dagger_rounds: int = 2
    dagger_patterns: int = 200  # network rollouts per DAgger round
    forms: list[str] = field(default_factory=lambda: ["structured", "direct"])
    form: str = "structured"  # the form written to --install / reported as the default
    network: NetworkParams = field(default_factory=NetworkParams)
    factored: FactoredParams = field(default_factory=FactoredParams)
    optim: OptimParams = field(default_factory=OptimParams)
    seed: int = 0
    workers: int = 2
    out_dir: str = "out/train"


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

    req(cfg.teacher in ("rives", "ibvs"), "teacher", f"must be rives or ibvs, got {cfg.teacher!r}")
    req(0 <= cfg.seed < 2**32, "seed", f"must be in [0, 2^32), got {cfg.seed}")
    req(2 <= cfg.patterns <= 10**6, "patterns",
        "must be in [2, 10^6] (train and validation tasks)")
    req(cfg.dagger_patterns <= 10**6, "dagger_patterns", "must be <= 10^6")
    req(cfg.steps >= 2, "steps", "must be >= 2")
    req(cfg.noise >= 0 and 0 <= cfg.noise_fraction <= 1, "noise/noise_fraction",
        "must be >= 0 / in [0, 1]")
    req(cfg.jacobian_weight >= 0 and cfg.jacobian_every >= 1, "jacobian_weight/jacobian_every",
        "must be >= 0 / >= 1")
    req(cfg.dagger_rounds >= 0 and cfg.dagger_patterns >= 1, "dagger_rounds/dagger_patterns",
        "must be >= 0 / >= 1")
    req(len(cfg.forms) >= 1 and all(f in TRAIN_FORMS for f in cfg.forms), "forms",
        f"must be a non-empty subset of {TRAIN_FORMS}")
    req(100 * (len(cfg.forms) + 1) + cfg.dagger_rounds < EVAL_STREAM, "dagger_rounds",
        f"too many rounds: DAgger streams would reach the evaluation stream {EVAL_STREAM}")
    req(cfg.form in cfg.forms, "form", f"must be one of forms {cfg.forms}")
    req(len(cfg.network.hidden) >= 1 and all(h > 0 for h in cfg.network.hidden),
        "network.hidden", "must be positive widths")
    o = cfg.optim
    req(o.epochs >= 1 and o.batch_size >= 1 and o.lr > 0, "optim", "epochs, batch_size, lr > 0")
    req(o.dagger_lr >= 0, "optim.dagger_lr", "must be >= 0 (0: same as lr)")
    req(0 < o.val_fraction < 1, "optim.val_fraction", "must be in (0, 1)")
    req(o.dtype in ("float32", "float64"), "optim.dtype", "must be float32 or float64")
    req(o.threads >= 1, "optim.threads", "must be >= 1")
    cfg.ranges.check(source)


def layout_names(cfg: TrainConfig, form: str) -> list[str]:
    return list(cfg.network.direct_layout if form == "direct" else cfg.network.structured_layout)


# ----------------------------------------------------------------------------- one fit
def training_arrays(table: dict, layout: list) -> dict[str, np.ndarray]:
    """Inputs x, error e, label dq and group id (round, task) of the usable patterns."""
    keep = table["all_visible"].astype(bool)
    x = build_inputs(layout, table["dq_prev"][keep], table["s"][keep], table["s_desired"][keep],
                     table["q"][keep])
    e = table["s"][keep] - table["s_desired"][keep]
    group = task_group(table["round"][keep], table["stream"][keep], table["task"][keep])
    out = {"x": x, "e": e, "dq": table["dq"][keep], "group": group}
    if "has_G" in table and np.any(table["has_G"]):
        out["has_G"] = table["has_G"][keep].astype(bool)
        out["G"] = table["G"][keep]
    return out


TASKS_PER_STREAM = 10**6  # task indices < this (check_config bounds patterns)
STREAMS = 10**4  # stream ids < this (they stay below EVAL_STREAM)


def task_group(round_: np.ndarray, stream: np.ndarray, task: np.ndarray) -> np.ndarray:
    """The group id (round * STREAMS + stream) * TASKS_PER_STREAM + task of each pattern:
    one id per task and round, from which split_groups reads (stream, task) back."""
    r, s, t = (np.asarray(a, dtype=np.int64) for a in (round_, stream, task))
    if np.any((s < 0) | (s >= STREAMS)) or np.any((t < 0) | (t >= TASKS_PER_STREAM)):
        raise ValueError(f"task_group: streams must be in [0, {STREAMS}) and tasks in "
                         f"[0, {TASKS_PER_STREAM})")
    return (r * STREAMS + s) * TASKS_PER_STREAM + t


def task_draw(stream: int, task: int, seed: int) -> float:
    """The task's own seeded U(0, 1) draw that decides its fold."""
    return float(np.random.default_rng([int(seed), 77, int(stream), int(task)]).uniform())


def split_groups(group: np.ndarray, val_fraction: float, seed: int) -> np.ndarray:
    """Boolean validation mask over patterns: whole tasks, never part of one.

    group: task_group(round, stream, task) (training_arrays). A task (stream, index) is in
    the validation fold iff its own seeded draw is below val_fraction, so its fold does not
    depend on which other tasks are in the data: every task stays in one fold in every DAgger
    round (a re-drawn split let validation tasks of one round train the next). If no task
    draws below val_fraction, the one with the smallest draw validates.
    """
    group = np.asarray(group, dtype=np.int64)
    key = group % (STREAMS * TASKS_PER_STREAM)  # stream * TASKS_PER_STREAM + task
    ids = np.unique(key)
    draws = np.array([task_draw(i // TASKS_PER_STREAM, i % TASKS_PER_STREAM, seed)
                      for i in ids])
    val_ids = ids[draws < val_fraction]
    if len(val_ids) == 0:
        val_ids = ids[[int(np.argmin(draws))]]
    return np.isin(key, val_ids)


def fit_normalization(model: AnnNetwork, x: np.ndarray, e: np.ndarray, dq: np.ndarray) -> None:
    """Set the input z-score and output scaling buffers from training data."""
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    std = np.where(std > 1e-8, std, 1.0)  # a constant input is left unscaled
    if model.form == "direct":
        out_mean, out_scale = dq.mean(axis=0), dq.std(axis=0)
    else:
        y = dq / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), EPS_ERROR)
        out_mean, out_scale = np.zeros(6), np.sqrt(np.mean(y**2, axis=0))
    out_scale = np.where(out_scale > 1e-12, out_scale, 1.0)
    dt = model.in_mean.dtype
    model.in_mean.copy_(torch.as_tensor(mean, dtype=dt))
    model.in_std.copy_(torch.as_tensor(std, dtype=dt))
    model.out_mean.copy_(torch.as_tensor(out_mean, dtype=dt))
    model.out_scale.copy_(torch.as_tensor(out_scale, dtype=dt))


def normalized_targets(model: AnnNetwork, x, e, dq):
    """(zn, e_dir, y) tensors in training units (see AnnNetwork.forward_normalized)."""
    dt = model.in_mean.dtype
    xt, et, dqt = (torch.as_tensor(a, dtype=dt) for a in (x, e, dq))
    with torch.no_grad():
        zn = model.zscore(xt)
        if model.form == "direct":
            return zn, None, (dqt - model.out_mean) / model.out_scale
        norm = torch.linalg.norm(et, dim=1, keepdim=True).clamp_min(EPS_ERROR)
        return zn, et / norm, dqt / norm / model.out_scale


def fit(
    model: AnnNetwork,
    data: dict[str, np.ndarray],
    val_mask: np.ndarray,
    optim: OptimParams,
    epochs: int,
    seed: int,
    label: str,
    progress: bool = True,
    jacobian_weight: float = 0.0,
) -> dict:
    """Mini-batch Adam on the mean squared error (Eq. 38) in training units.

    jacobian_weight > 0 (structured form, data with "G"/"has_G") adds the gain-matrix term
    w * mean((M - M*)^2) / mean(M*^2) over the patterns that carry a teacher map (see
    gain_targets). Early stopping (on the dq term) restores the best validation epoch.
    Returns the history.
    """
    torch.manual_seed(seed)
    torch.set_num_threads(optim.threads)
    keep = np.ones(len(data["dq"]), bool)
    if model.form == "structured":  # dq / ||e|| is undefined at e = 0 (and dq = 0 there)
        keep = np.linalg.norm(data["e"], axis=1) > 1e-9
    tr, va = keep & ~val_mask, keep & val_mask
    zt, et, yt = normalized_targets(model, data["x"][tr], data["e"][tr], data["dq"][tr])
    zv, ev, yv = normalized_targets(model, data["x"][va], data["e"][va], data["dq"][va])
    use_jac = jacobian_weight > 0 and model.form == "structured" and "has_G" in data
    if use_jac:
        Mt, hg = gain_targets(model, data["G"][tr], data["e"][tr], data["dq"][tr],
                              data["has_G"][tr])
        m_ref = float(torch.mean(Mt[hg] ** 2))
    opt = torch.optim.Adam(model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=optim.lr_min)
    gen = torch.Generator().manual_seed(seed)
    n = len(yt)
    hist = {"train": [], "val": [], "lr": []}
    best = (float("inf"), None, -1)
    bar = tqdm(range(epochs), desc=f"train {label}", unit="epoch", disable=not progress,
               leave=False)
    for epoch in bar:
        model.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, optim.batch_size):
            idx = perm[i : i + optim.batch_size]
            pred = model.forward_normalized(zt[idx], None if et is None else et[idx])
            loss = torch.mean((pred - yt[idx]) ** 2)  # Eq. 38: 1/(NP) sum (t - y)^2
            if use_jac:
                jdx = idx[hg[idx]]
                if len(jdx):
                    M = model.gain_normalized(zt[jdx])
                    loss = loss + jacobian_weight * torch.mean((M - Mt[jdx]) ** 2) / m_ref
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        model.eval()
        with torch.no_grad():
            val = float(torch.mean((model.forward_normalized(zv, ev) - yv) ** 2))
        hist["train"].append(total / n)
        hist["val"].append(val)
        hist["lr"].append(opt.param_groups[0]["lr"])
        if not np.isfinite(val):
            raise RuntimeError(f"training {label}: validation loss is not finite at epoch "
                               f"{epoch}")
        if val < best[0]:
            best = (val, copy.deepcopy(model.state_dict()), epoch)
        bar.set_postfix(train=f"{total / n:.2e}", val=f"{val:.2e}")
        if epoch - best[2] >= optim.patience:
            break
    bar.close()
    model.load_state_dict(best[1])
    model.eval()
    hist["best_epoch"] = best[2]
    hist["best_val"] = best[0]
    hist["n_train"], hist["n_val"] = int(tr.sum()), int(va.sum())
    hist["val_dq_rmse_rad"] = dq_rmse(model, data["x"][va], data["e"][va], data["dq"][va])
    hist["train_dq_rmse_rad"] = dq_rmse(model, data["x"][tr], data["e"][tr], data["dq"][tr])
    return hist


def gain_targets(model: AnnNetwork, G: np.ndarray, e: np.ndarray, dq: np.ndarray,
                 has_G: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Targets M* (B, 6, 2N) for model.gain_normalized and the mask (B,) of rows with one.

    M* = consistent_gain(G, e, dq) / out_scale: the teacher's local map (B, 6 * 2N flattened)
    corrected to reproduce dq exactly, in training units.
    """
    dt = model.in_mean.dtype
    n_err = model.n_err
    Gm = G.reshape(-1, 6, n_err)
    Mt = consistent_gain(Gm, e, dq) / model.out_scale.numpy().astype(float)[None, :, None]
    Mt = np.where(has_G[:, None, None], Mt, 0.0)
    return torch.as_tensor(Mt, dtype=dt), torch.as_tensor(has_G, dtype=torch.bool)


def dq_rmse(model: AnnNetwork, x, e, dq) -> float:
    """RMS (over patterns and joints) of the network's dq minus the label, rad."""
    if len(dq) == 0:
        return float("nan")
    dt = model.in_mean.dtype
    with torch.no_grad():
        pred = model(torch.as_tensor(x, dtype=dt), torch.as_tensor(e, dtype=dt)).numpy()
    return float(np.sqrt(np.mean((pred - dq) ** 2)))


# ----------------------------------------------------------------------------- pipeline
def checkpoint_meta(cfg: TrainConfig, base: Scenario, form: str, layout: list, n_points: int,
                    period_s: float, x: np.ndarray, extra: dict) -> dict:
    teacher_params = dataclasses.asdict(getattr(base.controller, cfg.teacher))
    return {
        "input_layout": layout,
        "num_points": int(n_points),
        "teacher": cfg.teacher,
        "teacher_params": {k: v for k, v in teacher_params.items()},
        "period_s": float(period_s),
        "input_min": torch.as_tensor(x.min(axis=0)),
        "input_max": torch.as_tensor(x.max(axis=0)),
        "provenance": {
            "code_version": code_version(),
            "config": config_as_dict(cfg),
            "seed": int(cfg.seed),
            "scenario": cfg.scenario,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "torch": str(torch.__version__),
            **extra,
        },
    }


def train_pipeline(cfg: TrainConfig, out_dir: Path, workers: int | None = None,
                   progress: bool = True) -> dict:
    """Generate patterns, train every form in cfg.forms with DAgger, write the outputs.

    Writes out_dir/{dataset.npz, ann_<form>.pt, learning_curve.png, train.json} and the
    pattern shards out_dir/shards/ (a rerun reuses them: generation resumes). Returns the
    summary dict (also in train.json), with checkpoint paths and timings.
    """
    from common.io import atomic_write_json

    check_config(cfg, "<config>")
    workers = cfg.workers if workers is None else workers
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.forms == ["factored"]:
        return _factored_only(cfg, out_dir, workers, progress)
    if "factored" in cfg.forms:
        raise ValueError("forms: 'factored' is trained on its own (forms: [factored])")
    base = load_scenario(cfg.scenario)
    n_points = 8
    dtype = torch.float64 if cfg.optim.dtype == "float64" else torch.float32
    t0 = time.perf_counter()
    n_noisy = int(round(cfg.noise_fraction * cfg.patterns)) if cfg.noise > 0 else 0
    jac = cfg.jacobian_every if cfg.jacobian_weight > 0 and "structured" in cfg.forms else 0
    tabs = [generate_patterns(base, cfg.teacher, cfg.ranges, cfg.patterns - n_noisy, cfg.steps,
                              cfg.seed, workers, stream=0, progress=progress,
                              jacobian_every=jac, shard_dir=out_dir / "shards")]
    if n_noisy:
        tabs.append(generate_patterns(base, cfg.teacher, cfg.ranges, n_noisy, cfg.steps,
                                      cfg.seed, workers, stream=1, progress=progress,
                                      noise=cfg.noise, jacobian_every=jac,
                                      shard_dir=out_dir / "shards"))
    table0 = concat_tables([_per_pattern(t) for t in tabs])
    gen_time = {"teacher": time.perf_counter() - t0}
    n_points = table0["s"].shape[1] // 2
    period_s = 1.0 / base.camera.rate_hz
    summary: dict = {"teacher": cfg.teacher, "patterns_teacher": int(len(table0["dq"])),
                     "tasks_teacher": cfg.patterns, "forms": {}, "workers": workers,
                     "threads": cfg.optim.threads, "dtype": cfg.optim.dtype}
    dagger_tables = []
    histories = {}
    for fi, form in enumerate(cfg.forms):
        layout = make_layout(layout_names(cfg, form), n_points)
        data = training_arrays(table0, layout)
        val_mask = split_groups(data["group"], cfg.optim.val_fraction, cfg.seed)
        torch.manual_seed(cfg.seed)
        model = AnnNetwork(data["x"].shape[1], 2 * n_points, form, cfg.network.hidden,
                           cfg.network.activation).to(dtype)
        fit_normalization(model, data["x"][~val_mask], data["e"][~val_mask],
                          data["dq"][~val_mask])
        t1 = time.perf_counter()
        jw = cfg.jacobian_weight if form == "structured" else 0.0
        hist = [fit(model, data, val_mask, cfg.optim, cfg.optim.epochs, cfg.seed, f"{form} r0",
                    progress, jacobian_weight=jw)]
        train_time = time.perf_counter() - t1
        gen_dagger = 0.0
        tables = [table0]
        meta = checkpoint_meta(cfg, base, form, layout, n_points, period_s, data["x"], {})
        for r in range(1, cfg.dagger_rounds + 1):
            t2 = time.perf_counter()
            state = state_for_workers(model, meta)
            tab = generate_patterns(base, cfg.teacher, cfg.ranges, cfg.dagger_patterns,
                                    cfg.steps, cfg.seed, workers, stream=100 * (fi + 1) + r,
                                    policy="network", net_state=state, round_index=r,
                                    progress=progress, jacobian_every=jac if jw > 0 else 0,
                                    shard_dir=out_dir / "shards")
            tab["form"] = np.full(len(tab["dq"]), fi, dtype=np.int64)
            gen_dagger += time.perf_counter() - t2
            dagger_tables.append(tab)
            tables.append(tab)
            merged = concat_tables([_per_pattern(t) for t in tables])
            data = training_arrays(merged, layout)
            val_mask = split_groups(data["group"], cfg.optim.val_fraction, cfg.seed)
            t3 = time.perf_counter()
            o = cfg.optim
            o = dataclasses.replace(o, lr=o.dagger_lr) if o.dagger_lr > 0 else o
            hist.append(fit(model, data, val_mask, o, cfg.optim.dagger_epochs,
                            cfg.seed + r, f"{form} r{r}", progress, jacobian_weight=jw))
            train_time += time.perf_counter() - t3
        histories[form] = hist
        extra = {"generation_time_s": gen_time["teacher"] + gen_dagger, "out_dir": str(out_dir),
                 "train_time_s": train_time, "n_patterns": int(len(data["dq"])),
                 "dagger_rounds": cfg.dagger_rounds,
                 "val_loss": hist[-1]["best_val"],
                 "val_dq_rmse_rad": hist[-1]["val_dq_rmse_rad"]}
        meta = checkpoint_meta(cfg, base, form, layout, n_points, period_s, data["x"], extra)
        meta["metrics"] = {"val_loss": hist[-1]["best_val"],
                           "val_dq_rmse_rad": hist[-1]["val_dq_rmse_rad"],
                           "train_dq_rmse_rad": hist[-1]["train_dq_rmse_rad"]}
        path = save_checkpoint(out_dir / f"ann_{form}.pt", model, meta)
        summary["forms"][form] = {
            "checkpoint": str(path), "layout": layout, "n_in": int(data["x"].shape[1]),
            "generation_time_s": gen_time["teacher"] + gen_dagger,
            "dagger_generation_time_s": gen_dagger, "train_time_s": train_time,
            "pipeline_time_s": gen_time["teacher"] + gen_dagger + train_time,
            "n_patterns": int(len(data["dq"])),
            "rounds": [{k: h[k] for k in ("best_epoch", "best_val", "n_train", "n_val",
                                          "val_dq_rmse_rad", "train_dq_rmse_rad")}
                       for h in hist],
        }
    summary["teacher_generation_time_s"] = gen_time["teacher"]
    summary["total_time_s"] = time.perf_counter() - t0
    summary["default_form"] = cfg.form
    summary["checkpoint"] = summary["forms"][cfg.form]["checkpoint"]
    prov = {"teacher": cfg.teacher, "config": config_as_dict(cfg), "seed": cfg.seed,
            "code_version": code_version(), "input_blocks": "experiments.training.patterns",
            "layouts": {f: summary["forms"][f]["layout"] for f in cfg.forms},
            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
    all_tabs = [dict(_per_pattern(table0), form=np.full(len(table0["dq"]), -1, np.int64))]
    all_tabs += [_per_pattern(t) | {"form": t["form"]} for t in dagger_tables]
    save_dataset(out_dir / "dataset.npz", concat_tables(all_tabs), prov)
    from experiments.report_ann import plot_learning_curves

    plot_learning_curves(histories, out_dir / "learning_curve.png")
    atomic_write_json(out_dir / "train.json", summary)
    return summary


def _factored_only(cfg: TrainConfig, out_dir: Path, workers: int, progress: bool) -> dict:
    """train_pipeline for forms == [factored] (experiments.training.factored.train_factored)."""
    from common.io import atomic_write_json
    from experiments.report_ann import plot_learning_curves
    from experiments.training.factored import train_factored

    t0 = time.perf_counter()
    f = train_factored(cfg, out_dir, workers, progress)
    hists = f.pop("histories")
    summary = {"teacher": cfg.teacher, "patterns_teacher": f["n_patterns"],
               "tasks_teacher": cfg.patterns, "forms": {"factored": f}, "workers": workers,
               "threads": cfg.optim.threads, "dtype": cfg.optim.dtype,
               "teacher_generation_time_s": f["generation_time_s"],
               "total_time_s": time.perf_counter() - t0, "default_form": "factored",
               "checkpoint": f["checkpoint"]}
    plot_learning_curves({k: [h] for k, h in hists.items()}, out_dir / "learning_curve.png")
    atomic_write_json(out_dir / "train.json", summary)
    return summary


def _per_pattern(table: dict) -> dict:
    """The per-pattern columns of a table (drops the per-task ones)."""
    n = len(table["dq"])
    return {k: v for k, v in table.items()
            if not k.startswith("task_") and k != "form" and len(v) == n}
