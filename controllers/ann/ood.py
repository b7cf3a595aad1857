"""Out of distribution for the neural servo's laws (controllers.ann.law, .chapter): how far a
network input lies beyond its training box, and what a law may do then."""

from __future__ import annotations

import numpy as np

OOD_MARGIN = 0.05  # an input may exceed its training box by 5 % of its span before a flag
OOD_POLICIES = ("continue", "teacher", "stop")


def box_excess(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest excess of x beyond [lo, hi] per entry, in units of the span hi - lo (an
    entry with a zero span: of 1e-6), 0 inside; x, lo, hi (n,)."""
    if not ((x < lo) | (x > hi)).any():
        return 0.0
    span = np.maximum(hi - lo, 1e-6)
    return float(np.max(np.maximum(lo - x, x - hi) / span))
