"""`njit`: the one decorator of the compiled per-frame kernels (numba's nopython mode).

A kernel is a pure function of floats, ints, bools and numpy arrays of them (no Python
objects). It is compiled to machine code on its first call for the argument types seen, and
the code is cached on disk beside the source (`__pycache__`, or NUMBA_CACHE_DIR), so a later
process loads it instead of compiling it again. The arithmetic is IEEE: no fastmath (no
reassociation, no FMA contraction beyond what the compiler may prove exact), and
error_model "numpy" (a division by zero gives inf or nan, as numpy's does, rather than
raising), so a kernel returns numpy's answers up to the order of a few sums.

Why: the frame's numpy calls cost ~1 us of dispatch each for nanoseconds of arithmetic on
8 marks and a 6 x 6 Jacobian, and the Drake loop runs them after 20 plant steps with cold
caches (docs/speed.md). The kernels' callers keep their checks and their errors: a kernel
is called with inputs already checked.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numba

F = TypeVar("F", bound=Callable)

OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def njit(fn: F) -> F:
    """`fn` compiled by numba in nopython mode with the project's OPTIONS."""
    return numba.njit(**OPTIONS)(fn)
