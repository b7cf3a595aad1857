"""The virtual X display for RenderEngineGl: its own process group, a free display number,
stopped on every exit path of the process that started it (no Xvfb left running)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import simulation.render_camera as render_camera
import simulation.x_display as x_display
from simulation.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
CHILD = """
import os, signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (xdist ignores it)
os.environ.pop("DISPLAY", None)
from simulation.x_display import ensure_x_display
d = ensure_x_display()
assert os.environ["DISPLAY"] == d.name
mode = sys.argv[1]
if mode in ("normal", "sigterm"):  # a live GL connection to the server, as in a run
    import numpy as np
    from simulation.render_camera import StaticRenderer
    from vision.camera import PinholeCamera
    r = StaticRenderer(PinholeCamera(800, 800, 320, 240, 640, 480), np.zeros((1, 3)),
                       np.full(3, 0.02), renderer="gl")
    assert r.renderer.name == "gl"
    r.render(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4], [0, 0, 0, 1.0]]))
print(d.pid, d.name, os.getpgid(d.pid), os.getpgid(0), flush=True)
if mode == "normal":
    sys.exit(0)
if mode == "exception":
    raise RuntimeError("boom")
if mode == "sigint":
    os.kill(os.getpid(), signal.SIGINT)
time.sleep(60)  # sigterm / sigkill: the test sends the signal
"""


def _state(pid: int) -> str | None:
    """The process state letter of pid (None once it is gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return None


def _gone(pid: int, timeout_s: float = 10.0) -> bool:
    """pid has exited (gone, or a zombie waiting for an init that does not reap)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _state(pid) in (None, "Z", "X"):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("mode", ["normal", "exception", "sigint", "sigterm", "sigkill"])
def test_the_virtual_display_never_outlives_its_process(mode):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, mode], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().split()
        assert len(line) == 4, proc.stderr.read()
        pid, name, pgid, child_pgid = int(line[0]), line[1], int(line[2]), int(line[3])
        assert name.startswith(":")
        assert pgid == pid != child_pgid  # the server leads its own process group
        assert _state(pid) not in (None, "Z")  # it runs while its process does
        if mode in ("sigterm", "sigkill"):
            proc.send_signal(signal.SIGTERM if mode == "sigterm" else signal.SIGKILL)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    expected = {"normal": 0, "exception": 1, "sigint": -signal.SIGINT, "sigterm": -signal.SIGTERM,
                "sigkill": -signal.SIGKILL}[mode]
    assert rc == expected, proc.stderr.read()
    assert _gone(pid), f"Xvfb pid {pid} still running after a {mode} exit"


def test_each_server_takes_a_free_display_and_stops():
    a, b = x_display.start_xvfb(), x_display.start_xvfb()
    try:
        assert a.display != b.display
        assert x_display.display_answers(a.display) and x_display.display_answers(b.display)
    finally:
        x_display.stop_process_group(a)
        x_display.stop_process_group(b)
    assert a.poll() is not None and b.poll() is not None  # stopped and reaped
    assert not x_display.display_answers(a.display)


def test_no_display_and_no_xvfb(monkeypatch):
    """gl: a clear error naming the fix; auto: vtk, saying why."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(x_display, "XVFB", "Xvfb-not-installed")
    monkeypatch.setattr(x_display, "_virtual", None)
    monkeypatch.setattr(x_display, "_process", None)
    monkeypatch.setattr(render_camera, "_family_in_use", None)
    with pytest.raises(x_display.DisplayError, match="apt-get install xvfb"):
        render_camera.choose_renderer("gl")
    choice = render_camera.choose_renderer("auto")
    assert choice.name == "vtk" and "no X display" in choice.reason
    assert render_camera.choose_renderer("vtk").name == "vtk"


def test_gl_without_a_display_is_exit_2_from_the_cli(monkeypatch, tmp_path, capsys):
    import run

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(x_display, "XVFB", "Xvfb-not-installed")
    monkeypatch.setattr(x_display, "_virtual", None)
    monkeypatch.setattr(x_display, "_process", None)
    monkeypatch.setattr(render_camera, "_family_in_use", None)
    rc = run.main(["case_study", "--set", "camera.model=rendered", "--set",
                   "camera.renderer=gl", "--set", "duration_s=0.1", "--no-meshcat",
                   "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "camera.renderer=gl needs an X display" in err
    assert "Traceback" not in err


def test_one_engine_per_process(monkeypatch):
    """After VTK has rendered in a process, auto keeps VTK and gl is refused (not a crash)."""
    monkeypatch.setattr(render_camera, "_family_in_use", "vtk")
    assert render_camera.choose_renderer("auto").name == "vtk"
    with pytest.raises(ValueError, match="already renders with RenderEngineVtk"):
        render_camera.choose_renderer("gl")


def test_renderer_key_is_checked():
    with pytest.raises(ScenarioError, match="camera.renderer"):
        load_scenario("case_study", ["camera.renderer=opengl"])
    assert load_scenario("case_study", []).camera.renderer == "auto"
