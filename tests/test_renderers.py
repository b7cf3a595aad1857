"""RenderEngineGl and RenderEngineVtk on the same frames: the detections agree.

Drake's GL and VTK engines cannot share a process (GLX against EGL), so each renders the
same case-study postures in its own subprocess (gl under the virtual X display the project
starts itself); the detections are compared here, against each other and against the
analytic projection of the mark centres."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.kinematics import PumaKinematics
from simulation.build import resolve_task
from simulation.render_camera import MARK_RADIUS_M
from simulation.scenario import load_scenario
from vision.mark_detection import DetectorParams, detect_marks
from vision.marks import observe_marks
from vision.transforms import invert_pose

ROOT = Path(__file__).resolve().parent.parent
RENDER = """
import json, sys
import numpy as np
from simulation.render_camera import StaticRenderer
from simulation.scenario import load_scenario
from simulation.build import resolve_task
from models.kinematics import PumaKinematics
poses = np.array(json.loads(sys.argv[2]))
task = resolve_task(load_scenario("case_study", []), PumaKinematics())
r = StaticRenderer(task.camera, task.p_TM, task.target_size_m, renderer=sys.argv[1])
assert r.renderer.name == sys.argv[1], r.renderer
out = {}
for i, X_CT in enumerate(poses):
    out[f"rgba{i}"], out[f"depth{i}"] = r.render(X_CT)
np.savez(sys.argv[3], **out)
print(r.renderer)
"""


@pytest.fixture(scope="module")
def case():
    kin = PumaKinematics()
    task = resolve_task(load_scenario("case_study", []), kin)
    poses = [invert_pose(kin.X_WC((1 - a) * task.q0 + a * task.q_desired)) @ task.X_WT(0.0)
             for a in np.linspace(0.0, 1.0, 5)]
    return task, np.array(poses)


def _render(renderer: str, poses: np.ndarray, path: Path) -> tuple[str, dict]:
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # gl: our own Xvfb
    done = subprocess.run([sys.executable, "-c", RENDER, renderer, json.dumps(poses.tolist()),
                           str(path)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    with np.load(path) as f:
        return done.stdout.strip(), {k: f[k] for k in f.files}


def test_gl_and_vtk_detections_agree(case, tmp_path):
    task, poses = case
    gl_name, gl = _render("gl", poses, tmp_path / "gl.npz")
    vtk_name, vtk = _render("vtk", poses, tmp_path / "vtk.npz")
    assert gl_name.startswith("gl (RenderEngineGl") and vtk_name.startswith("vtk")
    params = DetectorParams(mark_radius_m=MARK_RADIUS_M)
    diffs, errors = [], {"gl": [], "vtk": []}
    for i, X_CT in enumerate(poses):
        uv, _, _ = observe_marks(task.camera, np.eye(4), X_CT, task.p_TM)
        dets = {name: detect_marks(images[f"rgba{i}"], images[f"depth{i}"], task.camera,
                                   params) for name, images in (("gl", gl), ("vtk", vtk))}
        assert dets["gl"].visible.all() and dets["vtk"].visible.all()  # all 8 on this path
        diffs.extend(np.linalg.norm(dets["gl"].uv - dets["vtk"].uv, axis=1))
        for name, d in dets.items():
            errors[name].extend(np.linalg.norm(d.uv - uv, axis=1))
            np.testing.assert_allclose(d.depth, dets["vtk"].depth, rtol=0, atol=1e-5)
        # The images themselves differ only in a few edge pixels of the marks.
        a, b = gl[f"rgba{i}"][..., :3].astype(int), vtk[f"rgba{i}"][..., :3].astype(int)
        assert np.mean(np.any(a != b, axis=-1)) < 0.01
    diffs = np.array(diffs)
    # Measured: RMS 0.04-0.05 px, max 0.08-0.12 px (the engines shade and tessellate the
    # 2.5 mm balls differently); each engine meets the accuracy goals against the truth.
    assert np.sqrt(np.mean(diffs**2)) <= 0.06 and diffs.max() <= 0.15
    for name, e in errors.items():
        e = np.array(e)
        assert np.sqrt(np.mean(e**2)) <= 0.1 and e.max() <= 0.3, name
