"""The runner's warning when the live Meshcat view listens beyond this machine.

`run.py <scenario> --meshcat-host 0.0.0.0` listens on every interface and says so on stderr.
No test here listens beyond loopback on the machine itself: this run is made in a network
namespace of its own (`unshare --net`, util-linux), whose only interface is its own
loopback, down, so "every interface" reaches nothing outside the run. The namespace is empty,
so Drake's Meshcat takes the first port of its range, 7000.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import run

ROOT = Path(__file__).resolve().parent.parent
WARNING = ("warning: the Meshcat live view listens on 0.0.0.0, not only on this machine: "
           "anyone who can reach it can open the scene and its controls")


def test_listening_on_every_interface_is_warned_by_the_runner(tmp_path):
    isolate = ["unshare", "--net"] + ([] if os.geteuid() == 0 else ["--map-root-user"])
    done = subprocess.run(
        [*isolate, sys.executable, "run.py", "case_study", "--meshcat-host", "0.0.0.0",
         "--set", "duration_s=0.1", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr  # 0.1 s: not converged (exit 1), no crash
    assert WARNING in done.stderr.splitlines()
    assert done.stdout.splitlines()[0] == "Meshcat live view: http://localhost:7000"


def test_listening_on_loopback_is_not_warned(tmp_path, capsys):
    assert run.main(["case_study", "--meshcat-host", "127.0.0.1", "--out", str(tmp_path),
                     "--set", "duration_s=0.1"]) == 1
    captured = capsys.readouterr()
    assert "warning" not in captured.err
    assert captured.out.startswith("Meshcat live view: http://127.0.0.1:")
