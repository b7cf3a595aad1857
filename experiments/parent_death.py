"""Pool processes die with their driver, even when the driver is SIGKILLed.

The local pool's workers are forked by multiprocessing's forkserver, itself a child of the
driver. Each of them asks Linux for SIGKILL when its parent dies (prctl PR_SET_PDEATHSIG):
the forkserver when the driver dies, the workers when the forkserver does. The workers call
`die_with_parent` from the pool initializer; the forkserver calls it when it imports this
module as a preload (`experiments.parallel._pool` names it), which it recognizes by the
driver's pid in $PUMA_POOL_DRIVER_PID being its parent's. Imported anywhere else, the
module does nothing.
"""

from __future__ import annotations

import os

DRIVER_ENV = "PUMA_POOL_DRIVER_PID"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(driver_pid: int) -> None:
    """This process gets SIGKILL when its parent exits; if the driver is already gone (it
    died before the prctl took effect), exit now."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the driver's finally still ends the pool
        pass
    try:
        os.kill(driver_pid, 0)
    except ProcessLookupError:
        os._exit(1)
    except PermissionError:
        pass


def _driver_pid() -> int | None:
    try:
        return int(os.environ.get(DRIVER_ENV, ""))
    except ValueError:
        return None


if (_pid := _driver_pid()) is not None and _pid == os.getppid() != os.getpid():
    die_with_parent(_pid)  # the forkserver, started by the driver
