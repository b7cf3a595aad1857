"""Figures and the one-screen summary of a run (matplotlib, written atomically as PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402
from models.kinematics import PumaKinematics  # noqa: E402
from models.puma560 import EFFORT_LIMITS  # noqa: E402
from models.target import MARK_COLORS  # noqa: E402
from simulation.metrics import feature_error_px  # noqa: E402
from simulation.task import ServoTask  # noqa: E402

POSE_LABELS = ("x (m)", "y (m)", "z (m)", r"$\theta u_x$ (rad)", r"$\theta u_y$ (rad)",
               r"$\theta u_z$ (rad)")


def mark_color(i: int):
    return MARK_COLORS[i % len(MARK_COLORS)][:3]


def plot_feature_paths(ax, uv: np.ndarray, uv_desired: np.ndarray, camera, label_prefix=""):
    """Chapter Fig. 11: the marks' paths on the image plane, start (o) and goal (x)."""
    n = uv_desired.shape[0]
    P = uv.reshape(len(uv), n, 2)
    for i in range(n):
        c = mark_color(i)
        ax.plot(P[:, i, 0], P[:, i, 1], "-", color=c, lw=1.2)
        ax.plot(P[0, i, 0], P[0, i, 1], "o", color=c, mfc="none", ms=7)
        ax.plot(uv_desired[i, 0], uv_desired[i, 1], "x", color=c, ms=8, mew=2)
    ax.set_xlim(0, camera.width)
    ax.set_ylim(camera.height, 0)  # image convention: v grows downward
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.plot([], [], "ko", mfc="none", label="start")
    ax.plot([], [], "kx", label="goal")
    ax.legend(loc="upper right", fontsize=8)


def figure_features(task: ServoTask, logs: dict, title: str):
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    plot_feature_paths(ax, logs["uv"], task.uv_desired, task.camera)
    ax.set_title(f"{title}: feature paths on the image plane (Fig. 11)")
    return fig


def figure_error(task: ServoTask, logs: dict, title: str):
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    err = feature_error_px(logs["uv"], task.uv_desired, logs["visible"])
    ax.semilogy(logs["uv_t"], np.maximum(err, 1e-12))  # clip only exact zeros
    ax.axhline(task.converge_px, color="k", ls="--", lw=0.8, label=f"{task.converge_px} px")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("RMS feature error (px)")
    ax.set_title(f"{title}: feature error")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_pose_error(logs: dict, title: str):
    """Chapter Fig. 12: the six-dimensional camera pose error approaching zero."""
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    e = logs["pose_error"]
    t = logs["pose_error_t"]
    for i in range(3):
        axes[0].plot(t, e[:, i], label=POSE_LABELS[i])
        axes[1].plot(t, e[:, 3 + i], label=POSE_LABELS[3 + i])
    axes[0].set_ylabel("position error (m)")
    axes[1].set_ylabel("rotation error (rad)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(fontsize=8, ncol=3)
        ax.grid(alpha=0.3)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].set_title(f"{title}: camera pose error, C relative to desired Cd (Fig. 12)")
    return fig


def figure_joints(task: ServoTask, logs: dict, title: str):
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True)
    t = logs["state_t"]
    q = logs["state"][:, :6]
    for j in range(6):
        axes[0].plot(t, q[:, j], label=f"q{j + 1}")
        axes[0].axhline(task.q_desired[j], color=f"C{j}", ls=":", lw=0.8)
    axes[0].set_ylabel("joint position (rad)")
    axes[0].legend(fontsize=8, ncol=6)
    tau = logs["torque"]
    for j in range(6):
        limit = EFFORT_LIMITS[j] * task.faults.torque_limit_scale
        axes[1].plot(logs["torque_t"], tau[:, j] / limit,
                     label=f"tau{j + 1}", lw=0.8)
    axes[1].set_ylabel("torque / effort limit")
    axes[1].set_xlabel("t (s)")
    axes[1].set_ylim(-1.05, 1.05)
    axes[1].legend(fontsize=8, ncol=6)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: joints (dotted: desired posture)")
    return fig


def arm_points(kin: PumaKinematics, q: np.ndarray) -> np.ndarray:
    """Joint origins and the camera position (8, 3) m for drawing the arm."""
    names = ["link1", "link2", "link3", "link4", "link5", "link6"]
    pts = [np.zeros(3), np.array([0.0, 0.0, 0.67183])]
    pts += [kin.pose(q, n)[:3, 3] for n in names[1:]]
    pts.append(kin.X_WC(q)[:3, 3])
    return np.array(pts)


def figure_top_view(task: ServoTask, logs: dict, title: str, kin: PumaKinematics):
    """Chapter Fig. 8: top view of the initial and desired postures and the target."""
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    for q, style, label in ((task.q0, "o-", "initial"), (task.q_desired, "s--", "desired")):
        p = arm_points(kin, q)
        ax.plot(p[:, 0], p[:, 1], style, label=f"{label} posture", lw=2, ms=4)
    if len(logs["state"]):
        q_end = logs["state"][-1, :6]
        p = arm_points(kin, q_end)
        ax.plot(p[:, 0], p[:, 1], ".-", color="0.5", label="final posture", lw=1)
    corners = (task.X_WT0[:3, :3] @ task.p_TM.T).T + task.X_WT0[:3, 3]
    for i, c in enumerate(corners):
        ax.plot(c[0], c[1], "o", color=mark_color(i), ms=5)
    ax.plot([], [], "ko", ms=4, label="target marks")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: top view (Fig. 8)")
    return fig


def write_run_figures(out_dir: Path, task: ServoTask, logs: dict, title: str,
                      kin: PumaKinematics) -> list[Path]:
    """All per-run figures; returns their paths."""
    figs = {
        "features.png": figure_features(task, logs, title),
        "feature_error.png": figure_error(task, logs, title),
        "pose_error.png": figure_pose_error(logs, title),
        "joints.png": figure_joints(task, logs, title),
        "top_view.png": figure_top_view(task, logs, title, kin),
    }
    paths = []
    for name, fig in figs.items():
        paths.append(atomic_savefig(fig, out_dir / name))
        plt.close(fig)
    return paths


def faults_line(m: dict) -> str:
    """The faults of a run with the time each was first raised; an `epipolar_degenerate` first
    raised once the run had converged is marked as expected (at the goal the baseline between
    the current and the desired camera is zero, so F is undefined: IBVS does not read F, and
    RIVES is in its final IBVS phase by then)."""
    faults, t_conv = m["faults"], m.get("time_to_converge_s")
    parts = []
    for name in sorted(faults):
        info = faults[name]
        t0 = info.get("first_time_s") if isinstance(info, dict) else None
        text = name if t0 is None else f"{name} from {t0:.2f} s"
        if name == "epipolar_degenerate" and t0 is not None and t_conv is not None \
                and t0 >= t_conv - 1e-9:
            text += " (after converging: zero baseline, F undefined; expected)"
        parts.append(text)
    return ", ".join(parts) or "none"


def _depth_lines(m: dict) -> list[str]:
    """The summary's depth line: the source, and its error against the truth."""
    src = m.get("sensing_depth")
    if src is None:
        return []
    err = m.get("depth_relative_error") or {}
    text = f"depth               {src}" + (" (the simulator's exact depths: an oracle)"
                                          if src == "true" else "")
    if src != "true" and err.get("median") is not None:
        text += (f", relative error median {100 * err['median']:.2f} %, "
                 f"p95 {100 * err['p95']:.2f} %")
    if m.get("depth_estimate_failed_frames"):
        text += f", {m['depth_estimate_failed_frames']} frames without a pose (fallback)"
    return [text]


def format_summary(name: str, m: dict) -> str:
    """The one-screen summary printed at the end of a run (metrics.json's values)."""
    t_conv, t_first = m["time_to_converge_s"], m.get("first_below_threshold_s")
    px = m.get("converge_px", 1.0)
    status = m["status"] if m["message"] in ("", m["status"]) else f"{m['status']} ({m['message']})"
    lines = [
        f"scenario            {name}",
        f"controller          {m['controller']} (seed {m['seed']})",
        f"status              {status}",
        f"feature error       {m['initial_feature_error_px']:.1f} px -> "
        f"{m['final_feature_error_px']:.3f} px (RMS over marks)",
        f"time to converge    {'-' if t_conv is None else f'{t_conv:.2f} s'}"
        f" ({'-' if m['iterations'] is None else m['iterations']} iterations; below {px:g} px "
        "from then on)",
        f"{f'first below {px:g} px':20s}{'-' if t_first is None else f'{t_first:.2f} s'}",
        f"peak torque         {m['peak_torque_Nm']:.1f} N m "
        f"(saturated {100 * m['torque_saturation_fraction']:.1f}% of the time)",
        f"peak joint speed    {m['peak_joint_speed_rad_s']:.2f} rad/s",
        f"camera path         {m['camera_path_length_m']:.3f} m",
        f"joint limits        {'VIOLATED' if m['joint_limit_violated'] else 'respected'}",
        f"faults              {faults_line(m)}",
        *_depth_lines(m),
        *[f"parameter           {note}" for note in m.get("controller_parameters", [])],
        *([f"tracking lag        {m['tracking_lag_px']:.2f} px (max over the last half)"]
          if m.get("tracking_lag_px") is not None else []),
        *([f"rendered camera     {m['camera_renderer']} ({m['camera_renderer_reason']}), "
           f"look {m.get('camera_look', 'n/a')}"]
          if m.get("camera_renderer") else []),
        f"wall time           {m['wall_time_s']:.2f} s for {m['end_time_s']:.2f} sim s "
        f"(real-time factor {m['real_time_factor'] or 0:.2f})",
    ]
    return "\n".join(lines)

