"""common.jit: a kernel compiles in nopython mode and keeps numpy's IEEE semantics."""

from __future__ import annotations

import numpy as np
import pytest

from common.jit import OPTIONS, njit


@njit
def _ratio_and_norm(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    out = np.empty_like(a)
    s = 0.0
    for i in range(a.shape[0]):
        out[i] = a[i] / b[i]
        s += a[i] * a[i]
    return out, np.sqrt(s)


def test_a_kernel_divides_by_zero_as_numpy_does_and_sums_exactly():
    a = np.array([3.0, -1.0, 0.0, 4.0])
    b = np.array([2.0, 0.0, 0.0, 1.0])
    out, norm = _ratio_and_norm(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = a / b
    np.testing.assert_array_equal(out, expected)  # 1.5, -inf, nan, 4: no ZeroDivisionError
    assert norm == 26.0 ** 0.5  # 9 + 1 + 0 + 16, exact in binary


def test_the_options_are_nopython_cached_and_ieee():
    assert OPTIONS["cache"] and not OPTIONS["fastmath"] and OPTIONS["error_model"] == "numpy"
    # nopython: the dispatcher compiled a native signature (no object-mode fallback)
    _ratio_and_norm(np.ones(2), np.ones(2))
    assert _ratio_and_norm.signatures
    assert _ratio_and_norm.nopython_signatures


class _Stop(Exception):
    pass


def test_a_signal_during_a_compile_is_raised_when_the_compile_is_over():
    """numba compiles through ctypes callbacks, where common.signals' exception would be
    printed and lost (the command then ran on, exit code 0): a SIGTERM sent while a kernel
    compiles reaches its handler only once the compile is done (the kernel is compiled;
    the handler in place before is back)."""
    import os
    import signal

    from numba.core import caching, event

    def stop(signum, frame):
        raise _Stop

    @njit
    def twice(x: float) -> float:
        return 2.0 * x

    class SigtermInside(event.Listener):
        def on_start(self, ev):
            os.kill(os.getpid(), signal.SIGTERM)
            signal.getsignal(signal.SIGTERM)  # (a bytecode or two for the handler to run)

        def on_end(self, ev):
            pass

    twice._cache = caching.NullCache()  # (a compile on every run, not a load from the cache)
    old = signal.signal(signal.SIGTERM, stop)
    try:
        with event.install_listener("numba:compile", SigtermInside()), \
                pytest.raises(_Stop):
            twice(1.5)
        assert twice.nopython_signatures  # the compile was not cut short
        assert signal.getsignal(signal.SIGTERM) is stop
        assert twice(1.5) == 3.0
    finally:
        signal.signal(signal.SIGTERM, old)
