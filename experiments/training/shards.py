"""State shards: one .npz per teacher rollout job, written as it finishes, so that the
trainer's state generation resumes and training reads what is on disk.

A shard is `<dir>/stream<S>_task<I>.npz`: the job's result arrays plus `fingerprint`, a
SHA-256 of everything that decides them (the job's scenario, teacher, ranges, seed, stream,
index, steps, noise). A shard whose fingerprint matches is reused; any other is recomputed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from common.io import atomic_savez
from experiments import parallel


def fingerprint(job: Any) -> str:
    """SHA-256 of the job's content (dataclass fields; arrays and tensors by their bytes)."""
    h = hashlib.sha256()
    _feed(h, job)
    return h.hexdigest()


def _feed(h, x: Any) -> None:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        h.update(type(x).__name__.encode())
        for f in dataclasses.fields(x):
            h.update(f.name.encode())
            _feed(h, getattr(x, f.name))
    elif isinstance(x, dict):
        for k in sorted(x, key=str):
            h.update(repr(k).encode())
            _feed(h, x[k])
    elif isinstance(x, list | tuple):
        h.update(f"seq{len(x)}".encode())
        for v in x:
            _feed(h, v)
    elif hasattr(x, "detach") and hasattr(x, "numpy"):  # a torch tensor
        _feed(h, x.detach().cpu().numpy())
    elif isinstance(x, np.ndarray):
        h.update(f"{x.dtype.str}{x.shape}".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    else:
        h.update(json.dumps(x, default=repr).encode())


def shard_path(shard_dir: Path, job: Any) -> Path:
    return Path(shard_dir) / f"stream{int(job.stream):05d}_task{int(job.index):06d}.npz"


def load_shard(path: Path) -> tuple[dict[str, Any], str]:
    """(result arrays, fingerprint); 0-d text arrays back to str."""
    try:
        with np.load(path, allow_pickle=False) as z:
            res = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"state shard {path}: cannot read it ({e})") from e
    fp = str(res.pop("fingerprint", ""))
    for k, v in res.items():
        if v.ndim == 0 and v.dtype.kind == "U":
            res[k] = str(v)
    return res, fp


def _save(path: Path, result: dict, fp: str) -> None:
    atomic_savez(path, fingerprint=np.array(fp), **{k: np.asarray(v) for k, v in result.items()})


def run_sharded(fn: Callable, jobs: list, shard_dir: Path | str, workers: int, desc: str,
                progress: bool = True) -> list[dict]:
    """fn(job) for every job without a valid shard, each result saved as it finishes; then
    every job's result read back from its shard, in job order. Raises after the run (the
    finished shards kept) if a job failed, naming how many of the jobs run failed and the
    first one's index in `jobs`."""
    shard_dir = Path(shard_dir)
    shard_dir.mkdir(parents=True, exist_ok=True)
    fps = [fingerprint(j) for j in jobs]
    todo = []
    for i, job in enumerate(jobs):
        p = shard_path(shard_dir, job)
        if not (p.is_file() and _shard_fingerprint(p) == fps[i]):
            todo.append(i)
    outs = []  # with each job's index in `jobs` (not in `todo`), for the error message
    for out in parallel.run(fn, [jobs[i] for i in todo], workers=workers,
                            desc=f"{desc}, {len(jobs) - len(todo)} shards reused",
                            unit="task", progress=progress):
        i = todo[out.index]
        if out.ok:
            _save(shard_path(shard_dir, jobs[i]), out.result, fps[i])
        outs.append(dataclasses.replace(out, index=i, result=None))
    parallel.raise_on_error(outs, desc)
    return [load_shard(shard_path(shard_dir, j))[0] for j in jobs]


def _shard_fingerprint(path: Path) -> str:
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["fingerprint"]) if "fingerprint" in z.files else ""
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return ""  # unreadable (e.g. torn): recomputed
