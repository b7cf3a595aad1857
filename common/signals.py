"""SIGINT and SIGTERM end every command the same way: as an exception the command catches.

`handle_stop_signals()` (run.py calls it once) makes SIGTERM raise `Terminated` and SIGINT
raise `Interrupted`, both KeyboardInterrupt subclasses, so the code that keeps what ran on
Ctrl-C (the simulator loop, the Monte Carlo stream, ...) does the same on SIGTERM. A second
signal while the command writes what ran ends the process at once, with the same exit code.

    try: ...
    except KeyboardInterrupt as e:
        status, code = stop_status(e), stop_exit_code(e)   # "terminated", 143
"""

from __future__ import annotations

import os
import signal
import sys

INTERRUPTED = "interrupted"  # SIGINT (Ctrl-C), exit code 130
TERMINATED = "terminated"  # SIGTERM (timeout, a cluster scheduler), exit code 143
STOP_STATUSES = (INTERRUPTED, TERMINATED)
EXIT_CODES = {INTERRUPTED: 128 + signal.SIGINT, TERMINATED: 128 + signal.SIGTERM}


class Interrupted(KeyboardInterrupt):
    """SIGINT arrived (Ctrl-C)."""

    status = INTERRUPTED


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived."""

    status = TERMINATED


_received: list[str] = []  # the statuses of the signals received, in order


def stop_status(exc: BaseException | None = None) -> str:
    """'terminated' for a SIGTERM, else 'interrupted' (a plain KeyboardInterrupt too)."""
    if exc is not None and getattr(exc, "status", None) in STOP_STATUSES:
        return exc.status
    return _received[0] if _received else INTERRUPTED


def stop_exit_code(status_or_exc: str | BaseException | None = None) -> int:
    """130 (interrupted) or 143 (terminated)."""
    status = status_or_exc if isinstance(status_or_exc, str) else stop_status(status_or_exc)
    return EXIT_CODES[status]


def _handler(signum: int, frame) -> None:  # noqa: ARG001 - the signal module's signature
    status = TERMINATED if signum == signal.SIGTERM else INTERRUPTED
    if _received:  # a second signal while the first one's results are being written
        print(f"\n{status} again: exiting now, without finishing the files", file=sys.stderr)
        sys.stderr.flush()
        os._exit(EXIT_CODES[_received[0]])
    _received.append(status)
    raise (Terminated if status == TERMINATED else Interrupted)()


def handle_stop_signals() -> None:
    """SIGINT -> Interrupted, SIGTERM -> Terminated, in the main thread of this process."""
    _received.clear()
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


def ignore_stop_signals() -> None:
    """For worker processes: the driver decides what a signal means and ends the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def raise_stop(status: str) -> None:
    """Raise the exception of a stop status (a law loop that caught it passes it on)."""
    raise (Terminated if status == TERMINATED else Interrupted)()
