"""A stop signal that arrives while a compiled kernel runs ends the command as
common.signals says (Terminated, exit 143), not as a SystemError.

numba's kernels box every array they return through a Python callback
(numba.core.serialize._numba_unpickle). A SIGTERM that arrived while the kernel ran had its
handler run in the first such callback; numba went on to box the next array with the
exception set, and the call ended in `SystemError: ... returned a result with an exception
set`: `run.py train` stopped by SIGTERM exited 1 with that traceback (2 of 8 tries) instead
of 143. common.jit's dispatcher re-raises the stop exception it finds among the
SystemError's causes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from common.paths import PROJECT_ROOT

SCRIPT = textwrap.dedent("""
    import sys, time
    import numpy as np
    from common import signals
    from common.jit import njit

    @njit
    def slow_three(x):  # a few ms of compiled work, then three arrays to box
        y = x.copy()
        for _ in range(200000):
            y = 0.5 * (y + x / (y + 1.0))
        return y, y + 1.0, 2.0 * y

    signals.handle_stop_signals()
    x = np.ones(3)
    slow_three(x)
    print("ready", flush=True)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            slow_three(x)
    except KeyboardInterrupt as e:
        sys.exit(signals.stop_exit_code(e))
    except SystemError as e:
        print("SystemError:", e, file=sys.stderr)
        sys.exit(1)
""")


def test_a_sigterm_while_a_kernel_runs_ends_as_terminated(tmp_path):
    script = tmp_path / "kernel_loop.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT),
           "NUMBA_CACHE_DIR": str(tmp_path / "numba_cache")}
    for _ in range(3):  # (the signal lands inside the kernel nearly every time)
        out = tmp_path / "out.txt"
        with open(out, "w") as o:
            proc = subprocess.Popen([sys.executable, str(script)], stdout=o,
                                    stderr=subprocess.PIPE, text=True, env=env)
            t_end = time.monotonic() + 120
            while "ready" not in out.read_text():
                assert proc.poll() is None and time.monotonic() < t_end, "no start"
                time.sleep(0.05)
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
        assert proc.returncode == 143, err
        assert "SystemError" not in err
