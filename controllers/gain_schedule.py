"""The gain lambda of a law: constant, or ViSP's adaptive gain lambda(||e||_inf).

ViSP's vpAdaptiveGain (initStandard(lambda_0, lambda_inf, lambda'_0)):

    lambda(x) = (lambda_0 - lambda_inf) exp(-lambda'_0 x / (lambda_0 - lambda_inf)) + lambda_inf

with x = ||e||_inf, the infinity norm of the task error, so lambda(0) = lambda_0,
lambda(inf) = lambda_inf and dlambda/dx(0) = -lambda'_0 (ViSP's "slope at zero" is its
magnitude). When lambda_0 = lambda_inf the gain is that constant (ViSP sets b = 0).

Every law feeds the schedule its task error in ViSP's units: normalized image coordinates
(px / f) for image features, m and rad for pose features, so one set of
(lambda_0, lambda_inf, lambda'_0) means the same for every law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GAIN_SCHEDULES = ("constant", "adaptive")


def adaptive_gain(x: float, lambda_0: float, lambda_inf: float, lambda_prime_0: float) -> float:
    """ViSP's lambda(x) (1/s) for x = ||e||_inf >= 0 (the task error's units)."""
    a = lambda_0 - lambda_inf
    if abs(a) <= np.finfo(float).eps:
        return float(lambda_inf)
    return a * math.exp(-(lambda_prime_0 / a) * x) + lambda_inf


@dataclass(frozen=True)
class GainSchedule:
    """kind 'constant' (gain (1/s) every frame) or 'adaptive' (ViSP's lambda(||e||_inf) with
    lambda_0, lambda_inf (1/s) and lambda_prime_0 (1/s per unit of error))."""

    kind: str = "constant"
    gain: float = 4.0
    lambda_0: float = 4.0
    lambda_inf: float = 0.4
    lambda_prime_0: float = 30.0

    def __post_init__(self) -> None:
        if self.kind not in GAIN_SCHEDULES:
            raise ValueError(f"gain schedule {self.kind!r}: expected one of {GAIN_SCHEDULES}")
        for key in ("gain", "lambda_0", "lambda_inf"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"gain schedule: {key} must be a finite gain > 0, got {v}")
        if not (math.isfinite(self.lambda_prime_0) and self.lambda_prime_0 >= 0):
            raise ValueError(f"gain schedule: lambda_prime_0 must be >= 0, "
                             f"got {self.lambda_prime_0}")

    @property
    def adaptive(self) -> bool:
        return self.kind == "adaptive"

    def __call__(self, error: np.ndarray) -> float:
        """The gain (1/s) for a task error vector `error` (ViSP's units, see the module)."""
        if self.kind == "constant":
            return self.gain
        e = np.asarray(error, dtype=float).reshape(-1)
        x = float(np.max(np.abs(e))) if e.size else 0.0
        return adaptive_gain(x, self.lambda_0, self.lambda_inf, self.lambda_prime_0)


def constant(gain: float) -> GainSchedule:
    """The constant schedule of `gain` (1/s)."""
    return GainSchedule("constant", float(gain))


def schedule_or_constant(schedule: GainSchedule | None, gain: float) -> GainSchedule:
    """A law's schedule: `schedule` if it is adaptive, else the constant one of `gain` (1/s)
    (a constant schedule or None both mean the law's own gain)."""
    return schedule if schedule is not None and schedule.adaptive else constant(gain)


def normalized_image_error(uv: np.ndarray, uv_desired: np.ndarray, fx: float,
                           fy: float) -> np.ndarray:
    """(uv - uv_desired) / (fx, fy) (N, 2): the pixel error in normalized image coordinates."""
    return (np.asarray(uv, float) - np.asarray(uv_desired, float)) / np.array([fx, fy])
