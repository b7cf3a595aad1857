"""Camera-view figures of a run: the rendered image at the start and at the end, with the
detected marks (x) and the desired ones (o); optionally an animated GIF of the whole run.

The images are re-rendered from the logged postures with the loop's renderer, lights and
perception geometry (`simulation.render_camera.StaticRenderer`, target only: the arm is never
in this camera's view in the scenarios here), and the loop's image faults are replayed with
the same seeds, so they are the frames the detector saw. The unfaulted camera's images are
dim (the DIM look keeps VTK's FXAA from acting, simulation/render_camera.py), so the figures
show them brightened by `CameraReplay.gain`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402
from diagrams.mark_detector import image_noise_rng  # noqa: E402
from models.kinematics import PumaKinematics  # noqa: E402
from simulation.render_camera import StaticRenderer, scene_look  # noqa: E402
from simulation.task import ServoTask  # noqa: E402
from vision.mark_detection import apply_image_faults, mark_colors  # noqa: E402
from vision.transforms import invert_pose  # noqa: E402

GIF_FPS = 10.0  # frames per second of the animation (every k-th camera frame)


class CameraReplay:
    """The camera image of frame k of a logged run (see the module docstring)."""

    def __init__(self, task: ServoTask, logs: dict[str, np.ndarray],
                 kinematics: PumaKinematics) -> None:
        self.task, self.logs, self.kin = task, logs, kinematics
        look = scene_look(task.faults, task.camera_look)
        self.renderer = StaticRenderer(task.camera, task.p_TM, task.target_size_m,
                                       task.faults.image_lighting_change, look=look)
        self.gain = look.display_gain  # display brightening (>= 1)
        dt = np.min(np.diff(logs["state_t"])) if len(logs["state_t"]) > 1 else task.period_s
        self.step = max(1, int(round(task.period_s / dt)))
        self.frames = len(logs["uv_t"])

    def image(self, k: int) -> np.ndarray:
        """(H, W, 3) uint8 image of frame k, with the run's image faults."""
        q = self.logs["state"][min(k * self.step, len(self.logs["state"]) - 1), :6]
        X_CT = invert_pose(self.kin.X_WC(q)) @ self.task.X_WT(k * self.task.period_s)
        rgba, _ = self.renderer.render(X_CT)
        f = self.task.faults
        rng = image_noise_rng(self.task.seed, k) if f.image_noise_std > 0 else None
        return apply_image_faults(rgba, f.image_noise_std, f.image_blur_px, rng)

    def shown(self, k: int) -> np.ndarray:
        """image(k) brightened by `gain` for display (H, W, 3) uint8."""
        img = self.image(k)
        if self.gain == 1.0:
            return img
        return np.clip(np.rint(img * self.gain), 0, 255).astype(np.uint8)

    def detected(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Logged features (N, 2) px of frame k and their visibility (N,) bool."""
        return (self.logs["uv"][k].reshape(-1, 2), self.logs["visible"][k].astype(bool))


def _draw(ax, image: np.ndarray, uv: np.ndarray, visible: np.ndarray, uv_desired: np.ndarray,
          title: str) -> None:
    ax.imshow(image, extent=(0, image.shape[1], image.shape[0], 0), interpolation="nearest")
    paint = mark_colors(len(uv_desired))[:, :3]  # the hues (either look's)
    colors = paint / paint.max(axis=1, keepdims=True)  # each hue at full value
    for i, (d, c) in enumerate(zip(uv_desired, colors, strict=True)):
        ax.plot(*d, "o", mfc="none", mec=c, ms=16, mew=1.2)
        if visible[i]:
            ax.plot(*uv[i], "x", color="white", ms=8, mew=0.7)
        ax.annotate(str(i), d, xytext=(7, -7), textcoords="offset points", color=c, fontsize=8)
    ax.set_xlim(0, image.shape[1])
    ax.set_ylim(image.shape[0], 0)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def write_camera_figures(out_dir: Path, task: ServoTask, logs: dict[str, np.ndarray], label: str,
                         kinematics: PumaKinematics, animation: bool = False) -> list[Path]:
    """camera_view.png (start | end), and camera_view.gif when `animation`. Returns paths."""
    replay = CameraReplay(task, logs, kinematics)
    if replay.frames == 0:
        return []
    last = replay.frames - 1
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.3))
    for ax, k, when in ((axes[0], 0, "start"), (axes[1], last, "end")):
        uv, vis = replay.detected(k)
        err = np.linalg.norm(uv - task.uv_desired, axis=1)[vis]
        rms = float(np.sqrt(np.mean(err**2))) if len(err) else float("nan")
        _draw(ax, replay.shown(k), uv, vis, task.uv_desired,
              f"{label}: {when}, t = {k * task.period_s:.2f} s, {int(vis.sum())} marks, "
              f"RMS error {rms:.2f} px")
    shown = "" if replay.gain == 1.0 else f"   (image shown {replay.gain:.1f}x brighter)"
    fig.text(0.5, 0.02, f"x detected   o desired{shown}", ha="center", fontsize=9)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    paths = [Path(out_dir) / "camera_view.png"]
    atomic_savefig(fig, paths[0], dpi=120)
    plt.close(fig)
    if animation:
        paths.append(write_camera_gif(Path(out_dir) / "camera_view.gif", replay))
    return paths


def write_camera_gif(path: Path, replay: CameraReplay) -> Path:
    """Every k-th camera frame (GIF_FPS frames per simulated second), marks overlaid."""
    from PIL import Image, ImageDraw

    task = replay.task
    stride = max(1, int(round(task.rate_hz / GIF_FPS)))
    colors = [tuple(int(255 * v) for v in c[:3] / c[:3].max())
              for c in mark_colors(task.num_points)]
    frames = []
    for k in range(0, replay.frames, stride):
        img = Image.fromarray(replay.shown(k))
        draw = ImageDraw.Draw(img)
        uv, vis = replay.detected(k)
        for i, (d, c) in enumerate(zip(task.uv_desired, colors, strict=True)):
            draw.ellipse([d[0] - 6, d[1] - 6, d[0] + 6, d[1] + 6], outline=c, width=1)
            if vis[i]:
                u, v = uv[i]
                draw.line([u - 4, v - 4, u + 4, v + 4], fill=(255, 255, 255), width=1)
                draw.line([u - 4, v + 4, u + 4, v - 4], fill=(255, 255, 255), width=1)
        draw.text((6, 6), f"t = {k * task.period_s:5.2f} s", fill=(230, 230, 230))
        frames.append(img.convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
    tmp = path.with_suffix(".tmp.gif")
    frames[0].save(tmp, save_all=True, append_images=frames[1:], loop=0,
                   duration=int(1000 / GIF_FPS))
    tmp.replace(path)
    return path
