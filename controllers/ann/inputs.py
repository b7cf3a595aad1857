"""The network's input layout: named blocks of normalized image quantities and joint values.

All image quantities are normalized image coordinates x = K^-1 [u v 1] of the controller's
camera (camera frame C: X right, Y down):

    dq_prev   6    rad    previous joint change dq_{k-1} = qdot_{k-1} T
    e         2N   -      feature error s - s*, rows (x1, y1, x2, y2, ...)
    e_dir     2N   -      e / ||e||  (zeros when ||e|| = 0)
    e_norm    1    -      ||e||
    s         2N   -      current features s
    s_desired 2N   -      desired features s*
    q         6    rad    joint positions

A layout is a list [[name, size], ...], the form stored in datasets and checkpoints.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

EPS_ERROR = 1e-12  # ||e|| (normalized units) below which the error direction is zero

INPUT_BLOCKS: dict[str, str] = {
    "dq_prev": "previous joint change dq_{k-1} = qdot_{k-1} T (6, rad)",
    "e": "feature error s - s* in normalized image coordinates (2N)",
    "e_dir": "feature error direction e / ||e||, zero at e = 0 (2N)",
    "e_norm": "feature error norm ||e|| in normalized image coordinates (1)",
    "s": "current features s in normalized image coordinates (2N)",
    "s_desired": "desired features s* in normalized image coordinates (2N)",
    "q": "joint positions (6, rad)",
}
DEFAULT_LAYOUTS: dict[str, tuple[str, ...]] = {
    "direct": ("dq_prev", "e", "s", "q"),  # the chapter's inputs
    "structured": ("dq_prev", "e_dir", "s", "q"),
}


def block_size(name: str, num_points: int) -> int:
    if name not in INPUT_BLOCKS:
        raise ValueError(f"unknown input block {name!r}: expected one of {list(INPUT_BLOCKS)}")
    if name in ("dq_prev", "q"):
        return 6
    if name == "e_norm":
        return 1
    return 2 * num_points


def make_layout(names: Sequence[str], num_points: int) -> list[list]:
    """[[name, size], ...] for the block names (the form stored in datasets and checkpoints)."""
    if len(names) == 0:
        raise ValueError("input layout is empty")
    if len(set(names)) != len(names):
        raise ValueError(f"input layout {list(names)} repeats a block")
    return [[str(n), block_size(n, num_points)] for n in names]


def check_layout(layout: object, num_points: int, source: str) -> list[list]:
    """Validate a stored layout against the block definitions; ValueError naming `source`."""
    if not isinstance(layout, list | tuple) or not layout:
        raise ValueError(f"{source}: input layout must be a non-empty list, got {layout!r}")
    out = []
    for item in layout:
        if not (isinstance(item, list | tuple) and len(item) == 2):
            raise ValueError(f"{source}: layout entry {item!r} is not [name, size]")
        name, size = item
        if name not in INPUT_BLOCKS:
            raise ValueError(f"{source}: layout block {name!r} is unknown to this code "
                             f"(known: {list(INPUT_BLOCKS)})")
        want = block_size(name, num_points)
        if int(size) != want:
            raise ValueError(f"{source}: layout block {name!r} has size {size}, but {want} "
                             f"for {num_points} features")
        out.append([str(name), int(size)])
    return out


def layout_width(layout: Sequence[Sequence]) -> int:
    return int(sum(int(s) for _, s in layout))


def build_inputs(
    layout: Sequence[Sequence],
    dq_prev: np.ndarray,
    s: np.ndarray,
    s_desired: np.ndarray,
    q: np.ndarray,
) -> np.ndarray:
    """Network inputs (B, n_in) from batches dq_prev (B, 6) rad, s, s* (B, 2N), q (B, 6) rad."""
    dq_prev, s, s_desired, q = (np.atleast_2d(np.asarray(a, float))
                                for a in (dq_prev, s, s_desired, q))
    e = s - s_desired
    norm = np.linalg.norm(e, axis=1, keepdims=True)
    e_dir = np.where(norm > EPS_ERROR, e / np.maximum(norm, EPS_ERROR), 0.0)
    blocks = {"dq_prev": dq_prev, "e": e, "e_dir": e_dir, "e_norm": norm, "s": s,
              "s_desired": s_desired, "q": q}
    return np.concatenate([blocks[name] for name, _ in layout], axis=1)


def error_vector(s: np.ndarray, s_desired: np.ndarray) -> np.ndarray:
    """e = s - s* (B, 2N), normalized image coordinates."""
    return np.atleast_2d(s) - np.atleast_2d(s_desired)
