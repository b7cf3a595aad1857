"""Out of distribution for the neural servo's laws (controllers.ann.law, .chapter): how far a
network input lies beyond its training box, and what a law may do then."""

from __future__ import annotations

import numpy as np

from common.jit import njit
from controllers.base import DIAG_INDEX, Command, Fault, ServoLaw, add_fault

OOD_MARGIN = 0.05  # an input may exceed its training box by 5 % of its span before a flag
OOD_POLICIES = ("continue", "teacher", "stop")


def box_excess(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest excess of x beyond [lo, hi] per entry, in units of the span hi - lo (an
    entry with a zero span: of 1e-6), 0 inside; x, lo, hi (n,) float. One compiled kernel
    (box_excess_kernel)."""
    return box_excess_kernel(np.asarray(x, dtype=float), np.asarray(lo, dtype=float),
                             np.asarray(hi, dtype=float))


@njit
def box_excess_kernel(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """0.0 when every x_i is inside [lo_i, hi_i], else max_i max(lo_i - x_i, x_i - hi_i) /
    max(hi_i - lo_i, 1e-6) over every entry (a NaN entry then gives NaN, as numpy's max)."""
    n = x.shape[0]
    outside = False
    for i in range(n):
        if x[i] < lo[i] or x[i] > hi[i]:
            outside = True
            break
    if not outside:
        return 0.0
    score = -np.inf
    for i in range(n):
        below, above = lo[i] - x[i], x[i] - hi[i]
        if np.isnan(below) or np.isnan(above):
            return np.nan
        score = max(score, max(below, above) / max(hi[i] - lo[i], 1e-6))
    return score


def apply_ood_policy(diag: np.ndarray, on_ood: str, ood_margin: float, teacher_law: ServoLaw | None,
                     obs, memory: np.ndarray, stop_memory: np.ndarray) -> Command | None:
    """What a learned law does on a frame whose diag["ood_score"] exceeds `ood_margin`: flag
    OUT_OF_DISTRIBUTION, then "stop" (zero command, OUT_OF_DISTRIBUTION_STOP, `stop_memory`)
    or "teacher" (the analytic law's command for this frame, with the score and the flag);
    None when the frame is in distribution or the policy is "continue" (the law goes on)."""
    if diag[DIAG_INDEX["ood_score"]] <= ood_margin:
        return None
    add_fault(diag, Fault.OUT_OF_DISTRIBUTION)
    if on_ood == "stop":
        add_fault(diag, Fault.OUT_OF_DISTRIBUTION_STOP)
        return Command(qdot=np.zeros(6), memory=stop_memory, diagnostics=diag)
    if on_ood == "teacher":
        cmd = teacher_law.command(obs, memory)
        d = cmd.diagnostics.copy()
        d[DIAG_INDEX["ood_score"]] = diag[DIAG_INDEX["ood_score"]]
        add_fault(d, Fault.OUT_OF_DISTRIBUTION)
        return Command(qdot=cmd.qdot, memory=cmd.memory, diagnostics=d)
    return None
