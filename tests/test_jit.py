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


def _kernel_tree(root, callee_value: float) -> None:
    """A tree laid out as this project's: common/jit.py (this one's), a kernel f in
    vision/callee.py and a kernel g in controllers/caller.py that calls f."""
    import shutil
    from pathlib import Path

    import common.jit as jit

    for package in ("common", "vision", "controllers"):
        (root / package).mkdir(exist_ok=True)
        (root / package / "__init__.py").write_text("")
    shutil.copy(Path(jit.__file__), root / "common" / "jit.py")
    (root / "vision" / "callee.py").write_text(
        "from common.jit import njit\n\n\n@njit\ndef f():\n"
        f"    return {callee_value!r}\n")
    (root / "controllers" / "caller.py").write_text(
        "from common.jit import njit\nfrom vision.callee import f\n\n\n@njit\ndef g():\n"
        "    return f() + 10.0\n")


def _run_caller(root) -> float:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", "from controllers.caller import g; print(g())"],
                         cwd=root, env=env, capture_output=True, text=True, timeout=300,
                         check=True)
    return float(out.stdout.strip())


def test_a_kernel_sees_an_edit_of_the_kernel_it_calls_in_another_file(tmp_path):
    """numba checks a cached kernel against its own file only: g (caller.py) cached with f
    (callee.py) compiled in was served with the OLD f after f's file changed. The cache is
    one per digest of all the kernels' sources (kernel_cache_dir), so the edit is seen, and
    an unchanged tree loads its cache (one directory per digest)."""
    _kernel_tree(tmp_path, 1.0)
    assert _run_caller(tmp_path) == 11.0
    _kernel_tree(tmp_path, 2.0)  # f edited; caller.py untouched
    assert _run_caller(tmp_path) == 12.0
    assert _run_caller(tmp_path) == 12.0
    digests = sorted(p.name for p in (tmp_path / "__pycache__" / "numba").iterdir())
    assert len(digests) == 2 and all(len(d) == 16 for d in digests)


def test_the_kernel_cache_is_keyed_on_kernel_modules_only_and_keeps_a_few_others(tmp_path):
    from common.jit import KEEP_OTHER_CACHES, kernel_cache_dir, kernel_sources_digest

    _kernel_tree(tmp_path, 1.0)
    d0 = kernel_sources_digest(tmp_path)
    (tmp_path / "vision" / "plain.py").write_text("X = 1\n")  # no kernel: not in the digest
    assert kernel_sources_digest(tmp_path) == d0
    (tmp_path / "vision" / "plain.py").write_text("from common.jit import njit  # @njit\n")
    assert kernel_sources_digest(tmp_path) != d0
    base = tmp_path / "cache"
    (base / "someone_elses").mkdir(parents=True)  # not a digest: never removed
    made = []
    for value in range(KEEP_OTHER_CACHES + 3):  # a new digest each time
        _kernel_tree(tmp_path, float(value))
        made.append(kernel_cache_dir(tmp_path, base))
    kept = sorted(p for p in base.iterdir() if p.name != "someone_elses")
    assert made[-1] in kept and len(kept) == KEEP_OTHER_CACHES + 1
    assert set(kept) == set(made[-(KEEP_OTHER_CACHES + 1):])
    assert (base / "someone_elses").is_dir()
