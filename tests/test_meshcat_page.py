"""The saved Meshcat recording opens in headless Chromium and shows the robot and target."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
from matplotlib.image import imread

from experiments.runner import run_scenario
from simulation.scenario import load_scenario

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--disable-quic", "--no-first-run",
    "--window-size=1024,768", "--virtual-time-budget=8000", "--hide-scrollbars",
]


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe, "Debian's chromium is required for this test (make test installs it)"
    return exe


def screenshot(html: Path, png: Path, profile: Path) -> np.ndarray:
    subprocess.run(
        [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}",
         html.resolve().as_uri()],
        check=True, capture_output=True, timeout=180,
    )
    return imread(png)[:, :, :3]


def scene_stats(img: np.ndarray) -> dict:
    px = img.reshape(-1, 3)
    r, g, b = px.T
    cream = (r > 0.70) & (g > 0.66) & (b > 0.55) & (r - b > 0.03) & (r - b < 0.25)
    saturated = (px.max(axis=1) - px.min(axis=1)) > 0.45  # coloured marks, frustum
    return {"std": float(img.std()), "cream": int(cream.sum()), "saturated": int(saturated.sum())}


def test_meshcat_recording_renders_robot_and_target(tmp_path):
    from simulation.visualization import start_meshcat

    meshcat, _ = start_meshcat("localhost")  # loopback only, as every test that listens
    meshcat.SetProperty("/Axes", "visible", False)  # its RGB triad would pass for marks
    s = load_scenario("case_study", ["duration_s=0.4"])
    run_scenario(s, "case_study", tmp_path / "run", meshcat=meshcat, progress=False,
                 figures=False)
    html = tmp_path / "run" / "meshcat.html"
    assert html.stat().st_size > 100_000
    stats = scene_stats(screenshot(html, tmp_path / "scene.png", tmp_path / "profile"))

    # Negative control: an empty Meshcat scene must fail the same checks.
    empty = tmp_path / "empty.html"
    empty_meshcat, _ = start_meshcat("localhost")
    empty_meshcat.SetProperty("/Axes", "visible", False)
    empty.write_text(empty_meshcat.StaticHtml())
    blank = scene_stats(screenshot(empty, tmp_path / "empty.png", tmp_path / "profile2"))
    print("scene", stats, "empty", blank)
    assert stats["std"] > 0.05, "the page is blank"
    assert stats["cream"] > 300, "the robot's cream colour is missing"
    assert stats["saturated"] > 20, "the target's coloured marks and the frustum are missing"
    assert blank["cream"] < 50 and blank["saturated"] < 5
