"""The servo target's geometry: a box with 8 coloured marks near its corners (frame T).

Pure numpy. Units: m.
"""

from __future__ import annotations

import numpy as np

# One colour per mark (RGBA), so the marks can be told apart in Meshcat and in figures.
MARK_COLORS = np.array(
    [
        [0.90, 0.10, 0.10, 1.0],
        [0.10, 0.65, 0.10, 1.0],
        [0.10, 0.30, 0.90, 1.0],
        [0.95, 0.75, 0.05, 1.0],
        [0.80, 0.10, 0.80, 1.0],
        [0.05, 0.80, 0.80, 1.0],
        [0.95, 0.45, 0.05, 1.0],
        [0.45, 0.25, 0.10, 1.0],
    ]
)
TARGET_COLOR = np.array([0.15, 0.15, 0.18, 0.35])


# Fixed, irregular displacement of each mark from its box corner, as a fraction of the corner
# vector. The 8 corners of an exact box are a critical configuration for the 8-point
# algorithm: they satisfy x^2 = a^2, y^2 = b^2 and z^2 = c^2, so they impose only 7 conditions
# on the quadrics through them, a quadric through both camera centres always exists, and
# the 8x9 design matrix has rank 7 for EVERY pair of views (F is never determined).
MARK_JITTER = np.array(
    [
        [0.00, 0.00, 0.00],
        [0.20, 0.00, 0.10],
        [0.00, -0.25, 0.00],
        [-0.10, 0.10, -0.30],
        [0.15, 0.10, 0.00],
        [0.00, 0.00, 0.25],
        [-0.20, 0.00, -0.10],
        [0.10, -0.15, 0.15],
    ]
)


def target_offset(t: np.ndarray | float, motion: str, velocity_mps=(0.0, 0.0, 0.0),
                  radius_m: float = 0.0, period_s: float = 1.0) -> np.ndarray:
    """The target's displacement p_WT(t) - p_WT(0) (m), (3,) for a scalar t (s) or (n, 3) for
    times t (n,); its orientation stays constant.

    motion: "static", "linear" (v t, velocity_mps in W) or "circular" (a circle of radius_m
    in the world x-y plane through the start, one turn per period_s, starting along +y).
    """
    t = np.asarray(t, dtype=float)
    if motion == "static":
        return np.zeros(t.shape + (3,))
    if motion == "linear":
        return t[..., None] * np.asarray(velocity_mps, dtype=float)
    if motion == "circular":
        w = 2.0 * np.pi / period_s
        return radius_m * np.stack([np.cos(w * t) - 1.0, np.sin(w * t), np.zeros_like(t)],
                                   axis=-1)
    raise ValueError(f"target motion kind {motion!r}: expected static, linear or circular")


def box_corners(size_m: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) m of a box of edge lengths size_m centred at the target origin."""
    h = 0.5 * np.asarray(size_m, dtype=float)
    signs = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)])
    return signs * h


def target_marks(size_m: np.ndarray) -> np.ndarray:
    """The 8 marks (8, 3) m in T: the box's corners, each pushed off by MARK_JITTER.

    Non-coplanar and not on a critical surface, so the fundamental matrix between two views
    of them is determined (see MARK_JITTER).
    """
    return box_corners(size_m) * (1.0 + MARK_JITTER)
