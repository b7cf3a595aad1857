"""Atomic file output: a file is either its old self or complete, never half-written."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write(path: Path | str, write: Callable[[Path], None]) -> Path:
    """Call write(tmp) on a temporary file beside `path`, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once at import: os.umask is process-wide, not thread-safe


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def atomic_write_json(path: Path | str, data: Any) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")


def atomic_savez(path: Path | str, **arrays: Any) -> Path:
    def write(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrays)

    return atomic_write(path, write)


def atomic_savefig(fig, path: Path | str, **kwargs: Any) -> Path:
    kwargs.setdefault("dpi", 120)
    kwargs.setdefault("bbox_inches", "tight")
    return atomic_write(path, lambda p: fig.savefig(p, format=Path(path).suffix[1:], **kwargs))


def to_plain(x: Any, nonfinite_to_none: bool = False) -> Any:
    """Numpy scalars and arrays, nested in dicts, lists and tuples, to plain Python (dict keys
    to str, tuples to lists). Non-finite floats stay floats (a stream that must round-trip
    exactly), or become None with nonfinite_to_none (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): to_plain(v, nonfinite_to_none) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_plain(v, nonfinite_to_none) for v in x]
    if isinstance(x, np.ndarray):
        return to_plain(x.tolist(), nonfinite_to_none)
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if (np.isfinite(x) or not nonfinite_to_none) else None
    return x


def to_jsonable(x: Any) -> Any:
    """to_plain with non-finite floats to None (what atomic_write_json writes)."""
    return to_plain(x, nonfinite_to_none=True)
