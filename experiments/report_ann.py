"""Figures of the neural servo: learning curves and the chapter's Figs. 10-14 (PNG, atomic)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from common.io import atomic_savefig  # noqa: E402


def plot_learning_curves(histories: dict[str, dict], path: Path | str) -> Path:
    """Training and validation loss (Eq. 38, training units) per epoch of each gain network
    (experiments.training.fit.fit_gain's histories, by network name)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for i, (name, h) in enumerate(histories.items()):
        ep = np.arange(len(h["train"]))
        ax.semilogy(ep, h["train"], color=f"C{i}", lw=1.0, alpha=0.6, label=f"{name} train")
        ax.semilogy(ep, h["val"], color=f"C{i}", lw=1.6, ls="--", label=f"{name} validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean squared error (normalized units)")
    ax.set_title("Learning curves of the gain networks (Eq. 38)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    out = atomic_savefig(fig, path)
    plt.close(fig)
    return out


JOINTS = [f"q{j + 1}" for j in range(6)]


def _save(fig, path: Path) -> Path:
    out = atomic_savefig(fig, path)
    plt.close(fig)
    return out


def figure_dq_error(case: dict, results: list[dict], teacher: str, n_iter: int = 60):
    """Fig. 10: per-step joint-change difference network - teacher, first n_iter iterations."""
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 8.6), sharex=True)
    n = min(n_iter, len(case["dq_net"]), len(case["dq_teacher"]))
    d = case["dq_net"][:n] - case["dq_teacher"][:n]
    for j in range(6):
        axes[0].plot(np.arange(n), d[:, j], label=JOINTS[j])
    axes[0].axhline(0, color="k", lw=0.5)
    axes[0].set_ylabel(r"$\Delta q_{net} - \Delta q_{" + teacher + "}$ (rad)")
    axes[0].set_title(f"Fig. 10: network minus {teacher}, per-step joint change (case study)")
    axes[0].legend(fontsize=8, ncol=6)
    # the iterations some task has (a run of fewer steps than n_iter, or tasks that all stop
    # early, would leave all-NaN columns: numpy warns and the curves break)
    lengths = [min(n_iter, len(r["dq_net"]), len(r["dq_teacher"])) for r in results]
    n_k = max(lengths, default=0)
    E = np.full((len(results), n_k), np.nan)
    for i, (r, m) in enumerate(zip(results, lengths, strict=True)):
        E[i, :m] = np.max(np.abs(r["dq_net"][:m] - r["dq_teacher"][:m]), axis=1)
    k = np.arange(n_k)
    axes[1].semilogy(k, np.nanmedian(E, axis=0), label="median task")
    axes[1].fill_between(k, np.nanpercentile(E, 10, axis=0), np.nanpercentile(E, 90, axis=0),
                         alpha=0.3, label="10-90%")
    axes[1].semilogy(k, np.nanmax(E, axis=0), "k:", lw=0.8, label="worst task")
    axes[1].axhline(4e-6, color="r", ls="--", lw=0.8, label="chapter: 4e-6 rad")
    axes[1].set_ylabel("max over joints |difference| (rad)")
    axes[1].set_title(f"held-out tasks ({len(results)})")
    axes[1].legend(fontsize=8)
    # The chapter's claim is per joint: the median task's |difference| for each joint.
    J = np.full((len(results), n_k, 6), np.nan)
    for i, (r, m) in enumerate(zip(results, lengths, strict=True)):
        J[i, :m] = np.abs(r["dq_net"][:m] - r["dq_teacher"][:m])
    for j in range(6):
        axes[2].semilogy(k, np.nanmedian(J[:, :, j], axis=0), label=JOINTS[j])
    axes[2].axhline(4e-6, color="r", ls="--", lw=0.8, label="chapter: 4e-6 rad")
    axes[2].set_ylabel("median task |difference| (rad)")
    axes[2].set_xlabel("iteration k")
    axes[2].set_title("per joint, held-out tasks")
    axes[2].legend(fontsize=8, ncol=4)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_features(case: dict, teacher: str):
    """Fig. 11: migration of the 8 features on the image plane, network and teacher."""
    from experiments.report import plot_feature_paths

    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4))
    for ax, key, title in ((axes[0], "uv_net", "network"), (axes[1], "uv_teacher", teacher)):
        uv = case[key]
        plot_feature_paths(ax, uv.reshape(len(uv), -1), case["uv_desired"], case["camera"])
        ax.set_title(f"Fig. 11: feature migration, {title}")
    return fig


def figure_pose(case: dict, period_s: float = 0.02):
    """Fig. 12: six-dimensional camera pose error of the network approaching zero."""
    from experiments.report import POSE_LABELS

    fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=True)
    e = case["pose_net"]
    k = np.arange(len(e))
    for i in range(3):
        axes[0].plot(k, e[:, i], label=POSE_LABELS[i])
        axes[1].plot(k, e[:, 3 + i], label=POSE_LABELS[3 + i])
    axes[0].set_ylabel("position error (m)")
    axes[1].set_ylabel("rotation error (rad)")
    axes[1].set_xlabel(f"iteration k (T = {period_s * 1e3:.0f} ms)")
    for ax in axes:
        ax.legend(fontsize=8, ncol=3)
        ax.grid(alpha=0.3)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].set_title("Fig. 12: network, camera pose error C relative to Cd (case study)")
    return fig


def figure_targets(results: list[dict], max_tasks: int = 20):
    """Fig. 13: the network converging for different target postures (held-out tasks)."""
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for r in results[:max_tasks]:
        k = np.arange(len(r["err_net"]))
        axes[0].semilogy(k, np.maximum(r["err_net"], 1e-6), lw=0.8)
        axes[1].semilogy(k, np.maximum(np.linalg.norm(r["pose_net"], axis=1), 1e-9), lw=0.8)
    axes[0].axhline(1.0, color="k", ls="--", lw=0.8, label="1 px")
    axes[0].set_ylabel("RMS feature error (px)")
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel("|6-D pose error| (m, rad)")
    axes[1].set_xlabel("iteration k")
    axes[0].set_title(f"Fig. 13: network on {min(max_tasks, len(results))} held-out target "
                      "postures")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_joint_diff(case: dict, results: list[dict], teacher: str, n_iter: int = 60):
    """Fig. 14: joint-space difference network - teacher along the trajectories."""
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    n = min(len(case["q_net"]), len(case["q_teacher"]))
    d = case["q_net"][:n] - case["q_teacher"][:n]
    for j in range(6):
        axes[0].plot(np.arange(n), d[:, j], label=JOINTS[j])
    axes[0].axvline(n_iter, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel(r"$q_{net} - q_{" + teacher + "}$ (rad)")
    axes[0].legend(fontsize=8, ncol=6)
    axes[0].set_title(f"Fig. 14: joint-space difference, network - {teacher} (case study)")
    m = min(min(len(r["q_net"]), len(r["q_teacher"])) for r in results)
    D = np.stack([np.max(np.abs(r["q_net"][:m] - r["q_teacher"][:m]), axis=1) for r in results])
    k = np.arange(m)
    axes[1].semilogy(k, np.maximum(np.median(D, axis=0), 1e-12), label="median task")
    axes[1].fill_between(k, np.maximum(np.percentile(D, 10, axis=0), 1e-12),
                         np.percentile(D, 90, axis=0), alpha=0.3, label="10-90%")
    axes[1].axhline(1e-3, color="r", ls="--", lw=0.8, label="target 1e-3 rad")
    axes[1].set_ylabel("max over joints |difference| (rad)")
    axes[1].set_xlabel("iteration k")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    return fig


def figure_sweep(sweep: dict, teacher: str):
    """Convergence rate against the start displacement (1 = the training range)."""
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    sc = sorted(sweep)
    ax.plot(sc, [100 * sweep[s]["convergence_rate"] for s in sc], "o-", label="network")
    ax.plot(sc, [100 * sweep[s]["teacher_convergence_rate"] for s in sc], "s--",
            label=teacher)
    ax.axvspan(0, 1.0, color="g", alpha=0.08, label="training range")
    ax.set_xlabel("displacement scale (x training range)")
    ax.set_ylabel("tasks converged below 1 px (%)")
    ax.set_ylim(-5, 105)
    ax.set_xlim(0, max(sc) * 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Convergence rate against displacement size")
    return fig


PHASE_NAMES = {1: "phase 1 (rotation)", 2: "phase 2 (translation)", 3: "phase 3 (IBVS)"}


def phase_error_table(results: list[dict], n_iter: int = 60) -> dict[int, np.ndarray]:
    """Per teacher phase p: (tasks, n_iter) max-over-joints |dq_net - dq_teacher| (rad), NaN
    where the teacher was not in phase p at that iteration. IBVS teachers count as phase 3;
    an iteration whose phase is not a finite number belongs to no phase."""
    out: dict[int, np.ndarray] = {}
    for i, r in enumerate(results):
        m = min(n_iter, len(r["dq_net"]), len(r["dq_teacher"]))
        err = np.max(np.abs(r["dq_net"][:m] - r["dq_teacher"][:m]), axis=1)
        ph = np.asarray(r.get("phase_teacher", np.zeros(m)), float)[:m]
        known = np.isfinite(ph)
        ph = np.where(ph < 0.5, 3.0, np.round(ph))  # NaN stays NaN: equal to no phase
        for p in np.unique(ph[known]).astype(int):
            E = out.setdefault(int(p), np.full((len(results), n_iter), np.nan))
            E[i, :m] = np.where(ph == p, err, np.nan)
    return out


def figure_phase_error(results: list[dict], teacher: str, n_iter: int = 60):
    """Per-step error against iteration, split by the teacher's phase (median and worst)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    k = np.arange(n_iter)
    for i, (p, E) in enumerate(sorted(phase_error_table(results, n_iter).items())):
        n = np.sum(np.isfinite(E), axis=0)
        Ef = np.where(np.isfinite(E), E, -np.inf)
        cols = n > 0
        med = np.full(n_iter, np.nan)
        worst = np.full(n_iter, np.nan)
        med[cols] = [np.median(E[np.isfinite(E[:, j]), j]) for j in np.nonzero(cols)[0]]
        worst[cols] = np.max(Ef[:, cols], axis=0)
        name = PHASE_NAMES.get(p, f"phase {p}") if teacher == "rives" else "IBVS"
        ax.semilogy(k, med, color=f"C{i}", label=f"{name}: median ({int(np.isfinite(E).sum())}"
                    f" steps)")
        ax.semilogy(k, worst, color=f"C{i}", ls=":", lw=0.8, label=f"{name}: worst task")
    ax.axhline(1e-4, color="r", ls="--", lw=0.8, label="goal: 1e-4 rad RMS")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("max over joints |dq_net - dq_teacher| (rad)")
    ax.set_title(f"Per-step error by {teacher}'s phase ({len(results)} held-out tasks)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def write_compare_figures(out: Path, case: dict, results: list[dict], sweep: dict,
                          teacher: str) -> list[Path]:
    out = Path(out)
    return [
        _save(figure_dq_error(case, results, teacher), out / "fig10_dq_error.png"),
        _save(figure_features(case, teacher), out / "fig11_features.png"),
        _save(figure_pose(case), out / "fig12_pose_error.png"),
        _save(figure_targets(results), out / "fig13_targets.png"),
        _save(figure_joint_diff(case, results, teacher), out / "fig14_joint_diff.png"),
        _save(figure_sweep(sweep, teacher), out / "convergence_vs_displacement.png"),
        _save(figure_phase_error(results, teacher), out / "dq_error_by_phase.png"),
    ]


def format_compare(m: dict) -> str:
    """The printed summary of compare.json (experiments.compare)."""
    from experiments.evaluation import ITERATIONS

    def f(x, fmt=".3g"):
        return "n/a" if x is None else format(x, fmt)

    window = min(ITERATIONS, m.get("rollout_steps", ITERATIONS))  # a shorter --steps: its own

    lines = [
        f"network vs teacher  teacher {m['teacher']}, {m['tasks']} held-out tasks"
        + (f" ({m['family']} family, streams {m['evaluation_streams']}; pooled below)"
           if "evaluation_streams" in m else ""),
        f"convergence (<1px)  network {100 * m['convergence_rate']:.0f}%, teacher "
        f"{100 * m['teacher_convergence_rate']:.0f}% (in the training range)",
        f"dq step error       RMS {f(m['dq_step_error_rms_rad'])} rad, max "
        f"{f(m['dq_step_error_max_rad'])} rad over {window} iterations (chapter: 4e-6)",
        "dq step error/joint median |diff| " + " ".join(
            f"{f(v)}" for v in m["dq_step_error_by_joint"]["median_abs_rad"]) + " rad (q1..q6); "
        "within 4e-6: " + " ".join(
            f"{100 * v:.0f}%" for v in m["dq_step_error_by_joint"]["within_chapter_fraction"]),
        f"dq label error      RMS {f(m['dq_label_error_rms_rad'])} rad, max "
        f"{f(m['dq_label_error_max_rad'])} rad (teacher at the network's states)",
        f"joint trajectories  median task max |q_net - q_teacher| "
        f"{f(m['joint_traj_diff_median_rad'])} rad (target 1e-3)",
        f"checkpoint's run    pattern generation "
        f"{f(m['checkpoint_generation_time_s'], '.1f')} s + training "
        f"{f(m['checkpoint_train_time_s'], '.1f')} s (recorded when the checkpoint was made, "
        f"{m.get('checkpoint_created')}; not re-measured here)",
    ]
    ci = m.get("ci95", {})
    if ci:
        lines.append(
            "pooled 95 % CI      convergence "
            f"{100 * ci['convergence_rate'][0]:.1f}-{100 * ci['convergence_rate'][1]:.1f} %, "
            f"step RMS {f(ci['dq_step_error_rms_rad'][0])}-"
            f"{f(ci['dq_step_error_rms_rad'][1])} rad, trajectory median "
            f"{f(ci['joint_traj_diff_median_rad'][0])}-"
            f"{f(ci['joint_traj_diff_median_rad'][1])} rad")
    for st in m.get("streams", []):
        lines.append(
            f"stream {st['stream']:<12} {st['tasks']} tasks: converged "
            f"{100 * st['convergence_rate']:.0f}% (teacher "
            f"{100 * st['teacher_convergence_rate']:.0f}%), step RMS "
            f"{f(st['dq_step_error_rms_rad'])} rad, trajectory median "
            f"{f(st['joint_traj_diff_median_rad'])} rad, switch-frame mismatches "
            f"{st['switch_mismatches']}, OOD tasks {st['ood_tasks']}")
    if m.get("worst_stream"):
        w = m["worst_stream"]
        lines.append(f"worst stream        converged {100 * w['convergence_rate']:.0f}%, step "
                     f"RMS {f(w['dq_step_error_rms_rad'])} rad, trajectory median "
                     f"{f(w['joint_traj_diff_median_rad'])} rad, switch mismatches "
                     f"{w['switch_mismatches']}"
                     + ("; per-joint median |diff| " + " ".join(
                         f(v) for v in w["dq_step_error_median_abs_by_joint_rad"])
                        + " rad (q1..q6)"
                        if "dq_step_error_median_abs_by_joint_rad" in w else ""))
    for name, b in m.get("baselines", {}).items():
        w = b.get("worst_stream", {})
        lines.append(
            f"baseline {name:10s} converged {100 * b['convergence_rate']:.1f}%"
            + (f" (worst stream {100 * w['convergence_rate']:.0f}%)" if w else "")
            + f", step RMS {f(b['dq_step_error_rms_rad'])} rad, trajectory median "
            f"{f(b['joint_traj_diff_median_rad'])} rad"
            + (" (the teacher itself: zero by definition)" if name == "teacher" else ""))
    for sc, v in m["displacement_sweep"].items():
        lines.append(f"displacement x{sc:<5} network {100 * v['convergence_rate']:.0f}%, "
                     f"teacher {100 * v['teacher_convergence_rate']:.0f}%")
    for name, v in m["drake_case_study"].items():
        lines.append(f"Drake loop {name:8s} {v['status']}, final "
                     f"{v['final_feature_error_px']:.3g} px, faults "
                     f"{', '.join(sorted(v['faults'])) or 'none'}")
    return "\n".join(lines)
