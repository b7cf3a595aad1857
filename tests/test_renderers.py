"""RenderEngineGl and RenderEngineVtk on the same frames: the detections agree.

Drake's GL and VTK engines cannot share a process (GLX against EGL), so each renders the
same case-study postures in its own subprocess (gl under the virtual X display the project
starts itself) and detects the marks there; the detections are compared here, against each
other and against the analytic projection of the mark centres.

RenderEngineVtk ends its colour pass with FXAA, which RenderEngineGl does not have; FXAA
leaves a pixel alone when the luma range of it and its 4 neighbours is below 1/16 (VTK's
hard contrast threshold). The unfaulted camera keeps every pixel's luma below that (marks of
one luma, a dim light: simulation/render_camera.py), so the two images are the same.
"""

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
from simulation.scenario import load_scenario
from vision.marks import observe_marks
from vision.transforms import invert_pose

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"
STRIDE = 2  # every other camera frame of the case study (125 of 250)
PIXEL_FRAMES = (0, 5, 20, 60, 124)  # of those, the ones compared pixel by pixel
RENDER = """
import json, sys
import numpy as np
from simulation.render_camera import StaticRenderer
from simulation.scenario import load_scenario
from simulation.build import resolve_task
from models.kinematics import PumaKinematics
from vision.mark_detection import detect_marks
poses = np.array(json.loads(sys.argv[2]))
keep = json.loads(sys.argv[4])
task = resolve_task(load_scenario("case_study", []), PumaKinematics())
r = StaticRenderer(task.camera, task.p_TM, task.target_size_m, renderer=sys.argv[1])
assert r.renderer.name == sys.argv[1], r.renderer
out = {"uv": [], "visible": [], "depth": [], "max_luma": []}
for i, X_CT in enumerate(poses):
    rgba, depth = r.render(X_CT)
    det = detect_marks(rgba, depth, task.camera, r.params)
    out["uv"].append(det.uv); out["visible"].append(det.visible); out["depth"].append(det.depth)
    out["max_luma"].append((rgba[..., :3] / 255.0 @ [0.299, 0.587, 0.114]).max())
    if i in keep:
        out[f"rgb{i}"] = rgba[..., :3]
np.savez(sys.argv[3], **out)
print(r.renderer)
"""


@pytest.fixture(scope="module")
def case():
    """The IBVS case study's camera-rate postures (the stored reference trajectory: 250
    frames of tests/data/case_study_reference.npz, every STRIDE-th) as target poses X_CT in
    the camera."""
    kin = PumaKinematics()
    task = resolve_task(load_scenario("case_study", []), kin)
    with np.load(DATA / "case_study_reference.npz") as f:
        q = f["ibvs_kinematic_q"]
    assert len(q) == 250
    poses = [invert_pose(kin.X_WC(qk)) @ task.X_WT(k * task.period_s) for k, qk in enumerate(q)]
    return task, np.array(poses[::STRIDE])


def _render(renderer: str, poses: np.ndarray, path: Path) -> tuple[str, dict]:
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # gl: our own Xvfb
    done = subprocess.run([sys.executable, "-c", RENDER, renderer, json.dumps(poses.tolist()),
                           str(path), json.dumps(PIXEL_FRAMES)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with np.load(path) as f:
        return done.stdout.strip(), {k: f[k] for k in f.files}


def test_gl_and_vtk_detect_the_same_marks_along_the_case_study(case, tmp_path):
    task, poses = case
    gl_name, gl = _render("gl", poses, tmp_path / "gl.npz")
    vtk_name, vtk = _render("vtk", poses, tmp_path / "vtk.npz")
    assert gl_name.startswith("gl (RenderEngineGl") and vtk_name.startswith("vtk")
    # Every pixel's luma below FXAA's hard threshold 1/16, in both engines' images.
    assert max(gl["max_luma"].max(), vtk["max_luma"].max()) < 1.0 / 16.0
    assert gl["max_luma"].min() > 0.04  # and the marks lit: their luma is 0.06 at the peak
    # All 8 marks in every frame (the case study never hides one), in both images.
    assert gl["visible"].all() and vtk["visible"].all()
    diffs = np.linalg.norm(gl["uv"] - vtk["uv"], axis=2)
    # Measured: 0 px on all 250 frames (RIVES' trajectory: max 0.039 px, two frames with a
    # pixel one grey level apart), against RMS 0.038 / max 0.117 px while FXAA acted on the
    # marks' edges (the old bright colours). The issue asks <= 0.05 px.
    assert diffs.max() <= 0.05, np.unravel_index(np.argmax(diffs), diffs.shape)
    np.testing.assert_allclose(gl["depth"], vtk["depth"], rtol=0, atol=1e-5)
    for name, d in (("gl", gl), ("vtk", vtk)):  # each against the truth: the accuracy goals
        e = np.concatenate([np.linalg.norm(uv - observe_marks(task.camera, np.eye(4), X_CT,
                                                              task.p_TM)[0], axis=1)
                            for uv, X_CT in zip(d["uv"], poses, strict=True)])
        assert np.sqrt(np.mean(e**2)) <= 0.1 and e.max() <= 0.3, name
    # The images themselves: the same but for a handful of pixels (measured: 0-1 a frame;
    # 600 a frame, up to 67 grey levels apart, while FXAA acted).
    for i in PIXEL_FRAMES:
        a, b = gl[f"rgb{i}"].astype(int), vtk[f"rgb{i}"].astype(int)
        assert np.count_nonzero(np.any(a != b, axis=-1)) <= 20, i


LIGHTING = """
import json, sys
import numpy as np
from models.kinematics import PumaKinematics
from simulation.build import resolve_task
from simulation.render_camera import StaticRenderer, needs_depth_image, scene_look
from simulation.scenario import load_scenario
from vision.mark_detection import detect_marks
poses = np.array(json.loads(sys.argv[2]))
task = resolve_task(load_scenario("case_study", ["camera.model=rendered",
                                                 "faults.image_lighting_change=-0.5"]),
                    PumaKinematics())
look = scene_look(task.faults, task.camera_look)
r = StaticRenderer(task.camera, task.p_TM, task.target_size_m, renderer=sys.argv[1],
                   lighting_change=task.faults.image_lighting_change, look=look)
assert r.renderer.name == sys.argv[1], r.renderer
out = {"visible": [], "visible_colour_only": [], "look": look.name,
       "depth_image": needs_depth_image(task)}
for X_CT in poses:
    rgba, depth = r.render(X_CT)
    loop = detect_marks(rgba, depth if out["depth_image"] else None, task.camera, r.params)
    out["visible"].append(loop.visible.tolist())
    out["visible_colour_only"].append(detect_marks(rgba, None, task.camera,
                                                   r.params).visible.tolist())
print(json.dumps(out))
"""


def test_vtk_with_a_lighting_fault_alone_hides_no_mark():
    """A lighting change alone gives the bright look, whose marks' edges VTK's FXAA darkens:
    the colour-only occluder test then hides marks that are in full view (measured along the
    case study at -50 % light: 50 of 2000 mark views; none with gl, none with the depth
    test). So the loop renders depth for it, as for the other image faults: on 4 of those
    frames of the IBVS reference (0, 5, 18, 75: 1-3 such marks each) every mark is
    visible, as the projection says (the case study never hides one)."""
    frames = np.array([0, 5, 18, 75])  # of the reference's 250 camera frames
    kin = PumaKinematics()
    task = resolve_task(load_scenario("case_study", []), kin)
    with np.load(DATA / "case_study_reference.npz") as f:
        q = f["ibvs_kinematic_q"][frames]
    picked = np.array([invert_pose(kin.X_WC(qk)) @ task.X_WT(k * task.period_s)
                       for k, qk in zip(frames, q, strict=True)])
    done = subprocess.run([sys.executable, "-c", LIGHTING, "vtk", json.dumps(picked.tolist())],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["look"] == "bright" and out["depth_image"] is True
    assert np.all(out["visible"]), out["visible"]
    # Without the depth image the colour test would hide some (what the loop did before).
    assert not np.all(out["visible_colour_only"])
