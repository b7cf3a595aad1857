"""Pool processes die with their driver, even when the driver is SIGKILLed.

The local pool's workers are forked by multiprocessing's forkserver, itself a child of the
driver. Each of them asks Linux for SIGKILL when its parent dies (prctl PR_SET_PDEATHSIG):
the forkserver when the driver dies, the workers when the forkserver does. The forkserver
arms itself when it imports this module as a preload (`experiments.parallel._pool` names
it), which it recognizes by the driver's pid in $PUMA_POOL_DRIVER_PID being its parent's;
it arms each worker it forks at the fork itself (an at-fork hook), before the worker runs
any code. After the prctl a process checks that its parent is still the one it was forked
by: if that parent died first, the process was re-parented and exits now (a dead driver not
yet reaped is a zombie that `kill(pid, 0)` still finds). A worker started otherwise (a
`spawn` pool: the driver is its parent) arms itself from the pool initializer
(`arm_worker`). Imported anywhere else, the module does nothing.
"""

from __future__ import annotations

import os

DRIVER_ENV = "PUMA_POOL_DRIVER_PID"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int) -> None:
    """This process gets SIGKILL when its parent exits; if its parent is no longer
    `parent_pid` (it died before the prctl took effect), exit now."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the driver's finally still ends the pool
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


def arm_worker(driver_pid: int) -> None:
    """In a pool worker (the pool initializer): one forked by the forkserver was armed at
    its fork; one spawned by the driver itself arms itself now."""
    if not _ARMED_AT_FORK:
        die_with_parent(driver_pid)


def _driver_pid() -> int | None:
    try:
        return int(os.environ.get(DRIVER_ENV, ""))
    except ValueError:
        return None


_FORKSERVER: int | None = None  # this process's pid, in the forkserver only
_ARMED_AT_FORK = False


def _arm_forked_worker() -> None:
    """At-fork hook of the forkserver, run in each child it forks (a worker), before the
    worker runs anything else; the worker's own children are not armed."""
    global _FORKSERVER, _ARMED_AT_FORK
    parent, _FORKSERVER = _FORKSERVER, None
    if parent is not None:
        die_with_parent(parent)
        _ARMED_AT_FORK = True


if (_pid := _driver_pid()) is not None and _pid == os.getppid() != os.getpid():
    die_with_parent(_pid)  # the forkserver, started by the driver
    _FORKSERVER = os.getpid()
    os.register_at_fork(after_in_child=_arm_forked_worker)
