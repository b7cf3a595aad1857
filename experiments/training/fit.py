"""Fitting one gain network (controllers.ann.network.GainNet) on its analytic labels, and the
one train/validation split (by task).

`fit_gain` is Adam with cosine decay on the mean squared error of the normalized gain
entries (the chapter's Eq. 38 in training units), keeping the best validation epoch.
`FitJob` / `run_fit_job` run one fit on a worker process of the executor (one torch thread).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

import numpy as np
import torch

from common import seeds
from controllers.ann.network import GainNet


def task_folds(stream: np.ndarray, task: np.ndarray, val_fraction: float,
               seed: int) -> np.ndarray:
    """Validation mask over samples of tasks (stream, index): a task is in the validation
    fold iff its own seeded draw (common.seeds.fold) is below val_fraction. The fold is a
    property of the task, so it does not depend on which other tasks are in the data."""
    keys = np.unique(np.stack([stream, task], 1), axis=0)
    val = {(int(s), int(t)) for s, t in keys
           if np.random.default_rng(seeds.fold(seed, s, t)).uniform() < val_fraction}
    return np.array([(int(s), int(t)) in val for s, t in zip(stream, task, strict=True)],
                    dtype=bool)


def fit_gain(net: GainNet, x: np.ndarray, y: np.ndarray, val: np.ndarray, params,
             epochs: int, seed: int, label: str, threads: int = 2,
             on_epoch=None) -> dict:
    """Fit `net` to labels y (B, rows, cols) at inputs x (B, n_in); val (B,) marks the
    validation samples; params: batch_size, lr, lr_min (experiments.training.train's
    NetworkParams); threads: torch's intra-op threads (the fit jobs use 1 each). Returns the
    history (per-epoch train and val loss, best epoch, relative RMS error of the validation
    gains). on_epoch(epoch, epochs) is called after each epoch (progress)."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    net.fit_normalization(x[~val], y[~val])
    dt = net.in_mean.dtype
    with torch.no_grad():
        zt = net.zscore(torch.as_tensor(x[~val], dtype=dt))
        y2 = y.reshape(len(y), -1)  # (B, rows * cols); a fold may be empty (few tasks)
        yt = (torch.as_tensor(y2[~val], dtype=dt) - net.out_mean) / net.out_scale
        zv = net.zscore(torch.as_tensor(x[val], dtype=dt))
        yv = (torch.as_tensor(y2[val], dtype=dt) - net.out_mean) / net.out_scale
    opt = torch.optim.Adam(net.parameters(), lr=params.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=params.lr_min)
    gen = torch.Generator().manual_seed(seed)
    n = len(yt)
    best = (float("inf"), None, -1)
    hist = {"train": [], "val": []}
    for epoch in range(epochs):
        net.train()
        perm = torch.randperm(n, generator=gen)
        tot = 0.0
        for i in range(0, n, params.batch_size):
            idx = perm[i:i + params.batch_size]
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
        if not np.isfinite(v):
            raise RuntimeError(f"training {label}: validation loss is not finite at epoch "
                               f"{epoch}")
        if v < best[0]:
            best = (v, copy.deepcopy(net.state_dict()), epoch)
        if on_epoch is not None:
            on_epoch(epoch + 1, epochs)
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
    params: object
    epochs: int
    seed: int
    dtype: str = "float32"
    progress_path: str | None = None  # written after every epoch: "epoch epochs"


def write_progress(path: str | None, epoch: int, epochs: int) -> None:
    """The epoch count of a running fit, for the driver's progress bar (a tiny atomic write;
    a driver on another machine simply sees none)."""
    if path is None:
        return
    from common.io import atomic_write_text

    atomic_write_text(path, f"{epoch} {epochs}\n")


def read_progress(path) -> int:
    """The epochs done of a fit (0 if its file is missing or unreadable)."""
    try:
        return int(open(path).read().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def run_fit_job(job: FitJob) -> tuple[str, dict, dict, dict]:
    """(name, network config, fitted state_dict, history) of one FitJob; the history carries
    cpu_time_s and cpu_pid: the CPU time its worker process has used so far."""
    import time

    dtype = torch.float64 if job.dtype == "float64" else torch.float32
    torch.manual_seed(job.seed)  # the initial weights too (a worker's RNG is not seeded)
    net = GainNet(**job.config).to(dtype)
    hist = fit_gain(net, job.x, job.y, job.val, job.params, job.epochs, job.seed, job.name,
                    threads=1, on_epoch=lambda e, n: write_progress(job.progress_path, e, n))
    hist["cpu_time_s"] = time.process_time()  # the worker's so far (start-up included)
    hist["cpu_pid"] = os.getpid()
    return job.name, job.config, {k: v.detach().clone() for k, v in net.state_dict().items()}, hist
