"""RIVES-specific metrics and figures: the epipolar error with its phase switch, and the
current/desired images with their epipolar lines (the chapter's Fig. 4 style).

Everything comes from the run's logs (simulation.simulate.collect_logs): the law's memory
(its phase and epipolar error per frame) and the loop's F estimate per frame, where that is
degenerate the law's calibrated pencil estimate (controllers.epipolar_task.normalized_fundamental).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402
from controllers.base import DIAG_INDEX, EpipolarStatus  # noqa: E402
from controllers.epipolar_task import normalized_fundamental  # noqa: E402
from controllers.rives import MEMORY  # noqa: E402
from experiments.report import mark_color  # noqa: E402
from simulation.task import ServoTask  # noqa: E402
from vision.camera import PinholeCamera  # noqa: E402
from vision.epipolar import epipolar_lines, epipolar_lines_in_first  # noqa: E402


def phase_times(logs: dict, period_s: float) -> dict:
    """When the law's output first reflects phase 2 (the 1 -> 2 switch) and phase 3 (IBVS).

    Times are the diagnostics log's sample times (s), iterations those times in frames of
    period_s; None if the phase was never reached (a run whose F is unusable from the start
    goes 1 -> 3 and has no phase switch).
    """
    d = logs["diagnostics"]
    t = logs["diagnostics_t"]
    ph = d[:, DIAG_INDEX["phase"]] if len(d) else np.zeros(0)
    out = {}
    for key, p in (("phase_switch", 2), ("final_phase", 3)):
        hit = np.flatnonzero(ph == p)
        out[f"{key}_time_s"] = float(t[hit[0]]) if len(hit) else None
        out[f"{key}_iteration"] = int(round(t[hit[0]] / period_s)) if len(hit) else None
    return out


def rives_metrics(logs: dict, period_s: float) -> dict:
    """The metrics.json additions for a rives run (phase_switch_time_s, ...)."""
    return phase_times(logs, period_s)


def epipolar_series(logs: dict) -> dict[str, np.ndarray]:
    """Per frame (K,): ||e||, ||L^+ e|| (rad) and whether an F was usable (else both 0).

    Read from the law's logged memory (controllers.rives.RivesMemory), not recomputed.
    """
    mem = np.atleast_2d(logs["memory"])
    e_norm = mem[:, MEMORY.index("e_norm")] if mem.size else np.zeros(0)
    phi_norm = mem[:, MEMORY.index("phi1_norm")] if mem.size else np.zeros(0)
    valid = logs["diagnostics"][:, DIAG_INDEX["epipolar_valid"]] > 0.5
    return {"e_norm": e_norm, "phi1_norm": phi_norm, "valid": valid[: len(e_norm)]}


def figure_epipolar_error(series: dict, phases: dict, title: str):
    """||e|| and ||L^+ e|| against iteration (log scale), the phase switch marked."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    k = np.arange(len(series["e_norm"]))
    ok = series["valid"]
    for key, label, style in (("e_norm", r"$\|e\|$ (epipolar error)", "-"),
                              ("phi1_norm", r"$\|L^+ e\|$ (rad)", "--")):
        y = np.ma.masked_where(~ok | (series[key] <= 0), series[key])
        ax.semilogy(k, y, style, label=label)
    for key, color, text in (("phase_switch_iteration", "C3", "phase 2 (translation)"),
                             ("final_phase_iteration", "C2", "phase 3 (IBVS finish)")):
        it = phases.get(key)
        if it is not None:
            ax.axvline(it, color=color, ls=":", lw=1.5, label=f"{text} at iteration {it}")
    ax.set_xlabel("iteration (camera frame)")
    ax.set_ylabel("error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: RIVES epipolar error")
    return fig


def _draw_lines(ax, lines: np.ndarray, camera: PinholeCamera) -> None:
    """Lines a u + b v + c = 0 (N, 3) clipped to the image, one colour per mark."""
    u = np.array([0.0, camera.width])
    v = np.array([0.0, camera.height])
    for i, (a, b, c) in enumerate(lines):
        if abs(b) >= abs(a):
            ax.plot(u, -(a * u + c) / b, "-", color=mark_color(i), lw=0.9, alpha=0.8)
        else:
            ax.plot(-(b * v + c) / a, v, "-", color=mark_color(i), lw=0.9, alpha=0.8)


def _image_axes(ax, camera: PinholeCamera, title: str) -> None:
    ax.set_xlim(0, camera.width)
    ax.set_ylim(camera.height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title, fontsize=9)


def figure_epipolar_lines(logs: dict, uv_desired: np.ndarray, camera: PinholeCamera,
                          frames: list[tuple[int, str]], title: str):
    """Fig. 4 style: per chosen frame, the current image with l_a = F^T x_d and the desired
    image with l_d = F x_a (F in pixels, x_d^T F x_a = 0); marks coloured per mark. F is the
    loop's logged estimate (or, where that was degenerate, the law's pencil estimate)."""
    uv, visible = logs["uv"], logs["visible"]
    n = uv_desired.shape[0]
    fig, axes = plt.subplots(len(frames), 2, figsize=(10.0, 3.9 * len(frames)), squeeze=False)
    K = camera.K
    K_inv = np.linalg.inv(K)
    for row, (k, label) in enumerate(frames):
        uvk = uv[k].reshape(n, 2)
        vis = visible[k] > 0.5
        F = logs["fundamental"][k].reshape(3, 3)
        valid = bool(EpipolarStatus(logs["epipolar_status"][k]).valid > 0.5)
        Fn, source = normalized_fundamental(F, valid, uvk, uv_desired, vis, camera)
        ax_a, ax_d = axes[row]
        if Fn is not None:
            F_px = K_inv.T @ Fn @ K_inv
            _draw_lines(ax_a, epipolar_lines_in_first(F_px, uv_desired[vis]), camera)
            _draw_lines(ax_d, epipolar_lines(F_px, uvk[vis]), camera)
        for i in range(n):
            ax_a.plot(*uvk[i], "o", color=mark_color(i), ms=6)
            ax_d.plot(*uv_desired[i], "s", color=mark_color(i), ms=6)
        what = f"F from {source}" if Fn is not None else "F undefined"
        _image_axes(ax_a, camera, f"current image, {label} (iteration {k}): "
                    r"$l_a = F^T x_d$" + f" ({what})")
        _image_axes(ax_d, camera, r"desired image: $l_d = F x_a$")
    fig.suptitle(f"{title}: epipolar lines (chapter Fig. 4 style)")
    fig.tight_layout()
    return fig


def write_rives_figures(out_dir: Path, task: ServoTask, logs: dict, title: str,
                        camera: PinholeCamera | None = None) -> list[Path]:
    """epipolar_error.png and epipolar_lines.png for a rives run; returns their paths."""
    cam = camera or task.camera
    uv = logs["uv"]
    if len(uv) == 0:
        return []
    phases = phase_times(logs, task.period_s)
    series = epipolar_series(logs)
    frames = [(0, "start")]
    k_sw = phases.get("phase_switch_iteration")
    if k_sw is not None and k_sw < len(uv):
        frames.append((k_sw, "phase switch"))
    paths = []
    for name, fig in (("epipolar_error.png", figure_epipolar_error(series, phases, title)),
                      ("epipolar_lines.png", figure_epipolar_lines(logs, task.uv_desired, cam,
                                                                   frames, title))):
        paths.append(atomic_savefig(fig, Path(out_dir) / name))
        plt.close(fig)
    return paths
