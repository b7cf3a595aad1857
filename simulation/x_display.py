"""An X display for Drake's RenderEngineGl: the one there is, or a virtual one (Xvfb).

RenderEngineGl renders through GLX and needs an X display; without one Drake refuses
("could not open the X display"). RenderEngineVtk renders headless (EGL) and needs none.
`ensure_x_display()` returns the display to use: $DISPLAY when it answers, else a virtual
X server this process starts itself, once, on first use:

- `Xvfb -displayfd` picks a free display number itself and writes it back when it is ready
  (no race between choosing a number and taking it);
- the server runs in its own session and process group (a Ctrl-C in the terminal reaches
  this process, not the server), so it is stopped only by us: killpg(SIGTERM), then SIGKILL;
- it is stopped on every exit path of this process (normal exit, an uncaught exception,
  SIGINT, SIGTERM, SIGKILL): it is started with PR_SET_PDEATHSIG, so the kernel sends it
  SIGTERM the moment this process ends, however it ends. Stopping it any earlier, e.g. from
  atexit, would be wrong: Drake's GL context keeps its X connection open to the end, and Xlib
  ends a process whose server went away with exit code 1 ("XIO: fatal IO error").
  `stop_virtual_display()` stops it explicitly (for a process that rendered nothing).
  (The kernel's "parent" here is the thread that started the server: call this from a
  thread that lives as long as the renderer, as the main thread and the pool workers do.)

Tested in tests/test_x_display.py (no Xvfb is left running after any of those exits).
"""

from __future__ import annotations

import ctypes
import functools
import os
import select
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass

XVFB = "Xvfb"
START_TIMEOUT_S = 10.0
SCREEN = "1280x1024x24"
PR_SET_PDEATHSIG = 1


class DisplayError(ValueError):
    """No X display could be found or started: the setting that asked for one (e.g.
    camera.renderer=gl) cannot be served here (a ValueError, so the CLI exits 2 with it)."""


@dataclass
class XDisplay:
    """An X display name (":N") and who provides it ("$DISPLAY" or "Xvfb pid P")."""

    name: str
    origin: str
    pid: int | None = None  # the Xvfb server's pid when this process started it


_lock = threading.Lock()
_virtual: XDisplay | None = None


def display_answers(name: str, timeout_s: float = 1.0) -> bool:
    """Whether the X display `name` (":N[.S]" or "host:N[.S]") accepts a connection."""
    host, _, rest = name.rpartition(":")
    try:
        number = int(rest.split(".")[0])
    except ValueError:
        return False
    try:
        if host in ("", "unix"):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(timeout_s)
                s.connect(f"/tmp/.X11-unix/X{number}")
        else:
            with socket.create_connection((host, 6000 + number), timeout=timeout_s):
                pass
    except OSError:
        return False
    return True


def _die_with_parent(parent_pid: int) -> None:  # runs in the child between fork and exec
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def start_xvfb(timeout_s: float = START_TIMEOUT_S) -> subprocess.Popen:
    """Start Xvfb on a display number of its choice; returns the process, its display in
    `.display` (":N"). Raises DisplayError (with Xvfb's own message) when it cannot."""
    exe = shutil.which(XVFB)
    if exe is None:
        raise DisplayError("no X display and no Xvfb to start one (Debian: apt-get install "
                           "xvfb; `make test` installs it)")
    read_fd, write_fd = os.pipe()
    try:
        proc = subprocess.Popen(
            [exe, "-displayfd", str(write_fd), "-screen", "0", SCREEN, "-nolisten", "tcp",
             "-noreset"],
            pass_fds=(write_fd,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, start_new_session=True,
            preexec_fn=functools.partial(_die_with_parent, os.getpid()))
    finally:
        os.close(write_fd)
    try:
        number = b""
        deadline = time.monotonic() + timeout_s
        while not number.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([read_fd], [], [], left)[0]:
                raise DisplayError(f"Xvfb did not start within {timeout_s:g} s")
            chunk = os.read(read_fd, 16)
            if not chunk:
                err = proc.communicate(timeout=timeout_s)[1].decode(errors="replace").strip()
                raise DisplayError(f"Xvfb exited with code {proc.returncode}: "
                                   f"{err.splitlines()[-1] if err else 'no message'}")
            number += chunk
    except BaseException:
        stop_process_group(proc)
        raise
    finally:
        os.close(read_fd)
    proc.stderr.close()
    proc.display = f":{int(number)}"
    return proc


def stop_process_group(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM to the process group of `proc` (its own), SIGKILL if it lingers; reaped."""
    if proc.poll() is not None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=timeout_s)
            return
        except subprocess.TimeoutExpired:
            continue


_process: subprocess.Popen | None = None


def stop_virtual_display() -> None:
    """Stop the virtual display this process started (if any) and forget it."""
    global _virtual, _process
    with _lock:
        proc, _process, _virtual = _process, None, None
    if proc is not None:
        stop_process_group(proc)
        if os.environ.get("DISPLAY") == getattr(proc, "display", None):
            del os.environ["DISPLAY"]


def ensure_x_display() -> XDisplay:
    """The X display RenderEngineGl will use: $DISPLAY if it answers, else a virtual one
    started (once per process) and exported as $DISPLAY. Raises DisplayError."""
    global _virtual, _process
    current = os.environ.get("DISPLAY", "")
    with _lock:
        if _virtual is not None and _process is not None and _process.poll() is None:
            return _virtual
        if current and display_answers(current):
            return XDisplay(current, "$DISPLAY")
        proc = start_xvfb()
        _process = proc
        _virtual = XDisplay(proc.display, f"Xvfb pid {proc.pid}, started by this process",
                            proc.pid)
        os.environ["DISPLAY"] = proc.display
    return _virtual
