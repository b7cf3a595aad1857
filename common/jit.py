"""`njit`: the one decorator of the compiled per-frame kernels (numba's nopython mode).

A kernel is a pure function of floats, ints, bools and numpy arrays of them (no Python
objects). It is compiled to machine code on its first call for the argument types seen, and
the code is cached on disk (kernel_cache_dir: `__pycache__/numba/<digest>` at the tree's
root, or under NUMBA_CACHE_DIR), so a later process loads it instead of compiling it again.
The arithmetic is IEEE: no fastmath (no reassociation, no FMA contraction beyond what the
compiler may prove exact), and
error_model "numpy" (a division by zero gives inf or nan, as numpy's does, rather than
raising), so a kernel returns numpy's answers up to the order of a few sums.

Why: the frame's numpy calls cost ~1 us of dispatch each for nanoseconds of arithmetic on
8 marks and a 6 x 6 Jacobian, and the Drake loop runs them after 20 plant steps with cold
caches (docs/speed.md). The kernels' callers keep their checks and their errors: a kernel
is called with inputs already checked.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import numba
from numba.core.registry import CPUDispatcher

F = TypeVar("F", bound=Callable)

ROOT = Path(__file__).resolve().parents[1]
# The packages whose modules define kernels (a module counts when its text has "@njit").
KERNEL_PACKAGES = ("common", "vision", "models", "controllers", "diagrams", "simulation",
                   "experiments")
KEEP_OTHER_CACHES = 3  # the most recent caches of other sources kept (e.g. other branches)


def kernel_sources_digest(root: Path = ROOT, packages: tuple[str, ...] = KERNEL_PACKAGES) -> str:
    """A digest (16 hex digits) of the path and text of every module under root/PACKAGE that
    defines a kernel: it changes whenever any kernel's source, or the source of a kernel it
    calls, does."""
    h = hashlib.sha256()
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            text = path.read_bytes()
            if b"@njit" in text:
                h.update(path.relative_to(root).as_posix().encode() + b"\0")
                h.update(text + b"\0")
    return h.hexdigest()[:16]


def kernel_cache_dir(root: Path = ROOT, base: Path | None = None) -> Path:
    """Where numba caches this tree's kernels: BASE/<kernel_sources_digest>, BASE =
    NUMBA_CACHE_DIR/puma_ibvs_kernels if NUMBA_CACHE_DIR is set, else root/__pycache__/numba.

    Why not numba's own place beside each source: numba checks a cached kernel against its
    own file only, so after an edit of a kernel in one file, a kernel in another file that
    calls it was served from the cache with the old callee compiled in (tests passed on
    stale code; docs/mutation.md). One cache per digest of all the kernels' sources cannot
    be stale. The caches of other digests (BASE's folders named by a digest, nothing else)
    are removed but the KEEP_OTHER_CACHES newest."""
    if base is None:
        env = os.environ.get("NUMBA_CACHE_DIR")
        base = Path(env) / "puma_ibvs_kernels" if env else root / "__pycache__" / "numba"
    here = base / kernel_sources_digest(root)
    here.mkdir(parents=True, exist_ok=True)
    os.utime(here)  # (the newest: kept by other trees' processes sharing the base)
    others = sorted((d for d in base.iterdir() if d.is_dir() and d != here
                     and re.fullmatch(r"[0-9a-f]{16}", d.name)),
                    key=lambda d: d.stat().st_mtime, reverse=True)
    for old in others[KEEP_OTHER_CACHES:]:
        shutil.rmtree(old, ignore_errors=True)
    return here


def _use_kernel_cache_dir() -> None:
    """numba's cache directory for every kernel compiled in this process (set before the
    first kernel is declared: numba picks a kernel's cache place when it is decorated); a
    tree that cannot be written to keeps numba's own choice."""
    try:
        numba.config.CACHE_DIR = str(kernel_cache_dir())
    except OSError:
        pass


_use_kernel_cache_dir()

OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


# The signals a command stops on (common.signals): deferred while numba compiles a kernel.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_signals_deferred() -> Iterator[None]:
    """In the main thread: a SIGINT or SIGTERM that arrives in the block is only noted, and
    raised again (to the handler that was in place) when the block ends.

    Why: numba compiles, and loads from its cache, through llvmlite's ctypes callbacks; an
    exception raised in a ctypes callback is printed ("Exception ignored on calling ctypes
    callback function") and lost, so a SIGTERM or Ctrl-C whose handler (common.signals)
    ran there printed a traceback and the command ran on to its end with exit code 0.
    (Python runs signal handlers in the main thread only, so other threads need nothing.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def note(signum: int, frame) -> None:  # noqa: ARG001 - the signal module's signature
        pending.append(signum)

    saved = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    saved = {s: h for s, h in saved.items() if h is not None}  # (None: not set from Python)
    for s in saved:
        signal.signal(s, note)
    try:
        yield
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
        for s in pending:
            signal.raise_signal(s)


def njit(fn: F) -> F:
    """`fn` compiled by numba in nopython mode with the project's OPTIONS; its compilations
    (and cache loads: the first call for each argument type) run with the stop signals
    deferred (stop_signals_deferred). A call of compiled code does not pass through this
    wrapper."""
    dispatcher = numba.njit(**OPTIONS)(fn)
    compile_ = dispatcher.compile

    def compile_with_stop_signals_deferred(sig):
        with stop_signals_deferred():
            return compile_(sig)

    dispatcher.compile = compile_with_stop_signals_deferred  # numba calls self.compile(sig)
    dispatcher.__class__ = _StopSafeDispatcher  # (the same object, one Python call more)
    return dispatcher


def _stop_cause(exc: BaseException) -> KeyboardInterrupt | None:
    """The stop exception (common.signals' Terminated / Interrupted, a KeyboardInterrupt)
    in `exc`'s chain of causes, or None."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


class _StopSafeDispatcher(CPUDispatcher):
    """numba's dispatcher, whose call passes on a stop signal's exception as itself.

    A compiled kernel boxes every array it returns through a Python callback
    (numba.core.serialize._numba_unpickle); a SIGTERM or Ctrl-C that arrived while the
    kernel ran has its handler run there, and numba reports the exception as "SystemError:
    CPUDispatcher(...) returned a result with an exception set" (`run.py train` stopped by
    SIGTERM exited 1 with that traceback instead of 143). The call re-raises the stop
    exception found in the SystemError's causes; any other error is left as it is. Kernels
    calling kernels in compiled code do not pass through here."""

    def __call__(self, *args, **kwargs):
        try:
            return super().__call__(*args, **kwargs)
        except SystemError as e:
            stop = _stop_cause(e)
            if stop is None:
                raise
            raise stop from None
