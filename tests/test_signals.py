"""SIGINT and SIGTERM end every command the same way: what finished is kept, a status of
`interrupted` / `terminated` says how it ended, exit code 130 / 143, no traceback.

Each test starts the real command (`python run.py ...`) in a subprocess, waits until the
command has said it started work (its start line, and where one exists the first result on
disk), sends the signal to the command's process alone (as `timeout` or a scheduler would),
and reads what the command left behind. No timing is asserted: the waits only bound a hang.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.paths import PROJECT_ROOT

SIGNALS = [(signal.SIGINT, "interrupted", 130), (signal.SIGTERM, "terminated", 143)]
IDS = ["SIGINT", "SIGTERM"]
WAIT_S = 300  # a bound on a hang only (the machine is shared)


class Command:
    """`python run.py ARGS` in its own session, stdout/stderr to files."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.out, self.err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
        with open(self.out, "w") as o, open(self.err, "w") as e:
            self.proc = subprocess.Popen([sys.executable, "run.py", *args], cwd=PROJECT_ROOT,
                                         stdout=o, stderr=e, env=env, start_new_session=True)

    def wait_until(self, cond, what: str) -> None:
        t_end = time.monotonic() + WAIT_S
        while not cond():
            if self.proc.poll() is not None:
                pytest.fail(f"the command ended (rc {self.proc.returncode}) before {what}:\n"
                            f"{self.out.read_text()[-2000:]}\n{self.err.read_text()[-3000:]}")
            if time.monotonic() > t_end:
                self.kill()
                pytest.fail(f"no {what} within {WAIT_S} s")
            time.sleep(0.2)

    def printed(self, text: str) -> bool:
        return text in self.out.read_text()

    def stop(self, sig: int) -> tuple[int, str, str]:
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(WAIT_S)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"the command did not end within {WAIT_S} s of signal {sig}")
        return rc, self.out.read_text(), self.err.read_text()

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _status_is(path: Path, status: str) -> bool:
    try:
        return _json(path).get("status") == status
    except (OSError, ValueError):
        return False


def _no_traceback(err: str) -> None:
    assert "Traceback" not in err, err[-3000:]


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_a_scenario_run_keeps_its_log_and_figures(tmp_path, sig, status, code):
    out = tmp_path / "out"
    cmd = Command(tmp_path, "case_study", "--no-meshcat", "--out", str(out),
                  "--set", "duration_s=60")
    metrics = out / "case_study__duration_s=60" / "metrics.json"
    cmd.wait_until(lambda: _status_is(metrics, "running"), "the run started")
    time.sleep(1.5)  # into the simulator loop
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    m = _json(metrics)
    assert m["status"] == status and 0 < m["end_time_s"] < 60
    run = metrics.parent
    logs = np.load(run / "log.npz")
    assert logs["state_t"][-1] == pytest.approx(m["end_time_s"], abs=0.011)
    for png in ("features.png", "feature_error.png", "joints.png"):
        assert _is_png(run / png), png
    assert f"{status}: the run up to t = " in err


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_montecarlo_keeps_the_finished_trials(tmp_path, sig, status, code):
    out = tmp_path / "mc"
    cmd = Command(tmp_path, "montecarlo", "--kinematic", "--trials", "400", "--workers", "2",
                  "--quiet", "--out", str(out))
    stream = out / "trials.jsonl"
    cmd.wait_until(lambda: cmd.printed("montecarlo: 400 trials") and stream.is_file()
                   and stream.read_text().count("\n") >= 2, "two finished trials")
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    rows = [json.loads(x) for x in stream.read_text().splitlines()]
    s = _json(out / "summary.json")
    assert s["meta"]["status"] == status
    assert 2 <= len(rows) < 400 and s["controllers"]["ibvs"]["trials"] == len(rows)
    assert [r["trial"] for r in rows] == list(range(len(rows)))  # in job order, no gap
    assert (out / "trials.csv").read_text().count("\n") == len(rows) + 1
    assert any(_is_png(p) for p in out.glob("*.png"))
    assert f"{status}: {len(rows)} of 400 trials done" in err


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_versus_keeps_the_runs_that_ran(tmp_path, sig, status, code):
    out = tmp_path / "vs"
    cmd = Command(tmp_path, "versus", "--controllers", "ibvs,rives", "--duration", "60",
                  "--quiet", "--out", str(out))
    cmd.wait_until(lambda: cmd.printed("versus: ibvs, rives")
                   and _status_is(out / "ibvs" / "metrics.json", "running"), "the first run")
    time.sleep(1.5)
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    table = _json(out / "versus.json")
    assert table["status"] == status
    assert [r["controller"] for r in table["rows"]] == ["ibvs"]  # rives never started
    assert table["rows"][0]["status"] == status
    assert _is_png(out / "versus.png") and (out / "ibvs" / "log.npz").is_file()
    assert not (out / "rives").exists()


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_train_says_how_it_ended(tmp_path, sig, status, code):
    out = tmp_path / "train"
    cmd = Command(tmp_path, "train", "--config", "scenarios/training/default.yaml",
                  "--workers", "1", "--quiet", "--out", str(out))
    cmd.wait_until(lambda: cmd.printed("training: teacher"), "the start line")
    time.sleep(1.0)
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    rec = _json(out / "train.json")
    assert rec["status"] == status and rec["command"] == "train"
    assert f"{status}: run.py train stopped" in err


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_compare_says_how_it_ended(tmp_path, sig, status, code):
    out = tmp_path / "cmp"
    cmd = Command(tmp_path, "compare", "--tasks", "200", "--no-drake", "--workers", "1",
                  "--quiet", "--out", str(out))
    cmd.wait_until(lambda: cmd.printed("compare: "), "the start line")
    time.sleep(1.0)
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    rec = _json(out / "compare.json")
    assert rec["status"] == status and rec["command"] == "compare"


@pytest.mark.parametrize("sig, status, code", SIGNALS, ids=IDS)
def test_calibrate_says_how_it_ended(tmp_path, sig, status, code):
    out = tmp_path / "cal"
    cmd = Command(tmp_path, "calibrate", "--trials", "5000", "--quiet", "--out", str(out))
    cmd.wait_until(lambda: cmd.printed("calibrate: "), "the start line")
    time.sleep(1.0)
    rc, _, err = cmd.stop(sig)
    assert rc == code
    _no_traceback(err)
    rec = _json(out / "calibration.json")
    assert rec["status"] == status and rec["command"] == "calibrate"
