"""Private input-validation helpers shared by the :mod:`vision` modules."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vision.errors import NonFiniteInputError, VisionError


def as_array(
    x: object,
    name: str,
    *,
    tail: Sequence[int] = (),
    min_ndim: int | None = None,
    max_ndim: int | None = None,
) -> np.ndarray:
    """Return ``x`` as a float64 array after checking trailing shape and finiteness.

    ``tail`` is the required trailing shape (e.g. ``(3,)`` for points, ``(3, 3)`` for matrices).
    Raises :class:`VisionError` on a bad shape, :class:`NonFiniteInputError` on NaN/inf.
    """
    if type(x) is np.ndarray and x.dtype == np.float64:
        a = x
    else:
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise VisionError(f"{name}: cannot convert to a float array ({exc})") from exc
    tail = tuple(tail)
    if a.ndim < len(tail) or (tail and a.shape[a.ndim - len(tail) :] != tail):
        want = "(..., " + ", ".join(str(t) for t in tail) + ")" if tail else "any"
        raise VisionError(f"{name}: expected shape {want}, got {a.shape}")
    if min_ndim is not None and a.ndim < min_ndim:
        raise VisionError(f"{name}: expected at least {min_ndim} dimensions, got shape {a.shape}")
    if max_ndim is not None and a.ndim > max_ndim:
        raise VisionError(f"{name}: expected at most {max_ndim} dimensions, got shape {a.shape}")
    check_finite(a, name)
    return a


def check_finite(a: np.ndarray, name: str) -> None:
    """Raise :class:`NonFiniteInputError` naming ``name`` if ``a`` has NaN or inf."""
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))
        first = tuple(int(i) for i in bad[0]) if bad.size else ()
        raise NonFiniteInputError(
            f"{name}: {len(bad)} non-finite value(s) (NaN or inf), first at index {first}"
        )


def finite_result(x: np.ndarray, what: str) -> np.ndarray:
    """Return ``x``; raise NonFiniteInputError if a finite input over/underflowed into it."""
    if not np.isfinite(x).all():
        raise NonFiniteInputError(
            f"{what}: the result over- or underflowed (inputs beyond the range of doubles); "
            "rescale the inputs"
        )
    return x


def check_finite_scalar(x: float, name: str) -> float:
    """Return ``x`` as float after checking it is a finite real number."""
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"{name}: expected a real number, got {x!r}") from exc
    if not np.isfinite(v):
        raise NonFiniteInputError(f"{name}: must be finite, got {v}")
    return v


def check_positive_scalar(x: float, name: str, *, allow_zero: bool = False) -> float:
    """Return ``x`` as float after checking it is finite and > 0 (or >= 0)."""
    v = check_finite_scalar(x, name)
    if v < 0 or (v == 0 and not allow_zero):
        raise VisionError(f"{name}: must be {'>= 0' if allow_zero else '> 0'}, got {v}")
    return v


def homogeneous(x: np.ndarray) -> np.ndarray:
    """Append a trailing 1 to the last axis: (..., k) -> (..., k+1)."""
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)
