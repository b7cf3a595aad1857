"""Tests for the killable survivors of experiments/' held-out mutation sample of seed 6
(docs/mutation.md), written after that sample was measured (so not in its figure): what
each command, statistic and report does, against answers known by construction."""

from __future__ import annotations

import copy

import numpy as np

from simulation.scenario import load_scenario


# ----------------------------------------------------------------------------- compare
def test_compare_exits_2_on_an_unreadable_checkpoint(tmp_path, capsys):
    """Bad input is exit 2 with a named error (the project's rule), not another code."""
    from experiments import compare

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    code = compare.main(["--checkpoint", str(bad), "--no-drake", "--quiet",
                         "--out", str(tmp_path / "c")])
    assert code == 2
    assert "bad.pt" in capsys.readouterr().err


# ----------------------------------------------------------------------------- evaluation
def _task(stream, dq_net, dq_teacher, index=0):
    dq_net, dq_teacher = np.asarray(dq_net, float), np.asarray(dq_teacher, float)
    return {"index": index, "stream": stream, "err_net": np.array([5.0, 0.1]),
            "status_net": "converged", "err_teacher": np.array([5.0, 0.1]),
            "status_teacher": "converged", "converge_px": 1.0,
            "dq_net": dq_net, "dq_teacher": dq_teacher,
            "q_net": np.cumsum(dq_net, axis=0), "q_teacher": np.cumsum(dq_teacher, axis=0),
            "label_err": dq_net - dq_teacher, "ood_max": 0.0, "ood_frames": 0}


def test_the_step_rms_interval_covers_the_chapters_60_iterations_only():
    """Tasks of 100 frames whose network differs from its teacher by 1e-3 rad on every
    joint for the first 60 frames and by 1 rad after: the step RMS over the chapter's
    window is 1e-3 for every task, so its bootstrap interval is [1e-3, 1e-3], as the
    pooled point figure."""
    from experiments.evaluation import summarize_streams

    z = np.zeros((100, 6))
    d = z.copy()
    d[:60] = 1e-3
    d[60:] = 1.0
    res = [_task(1000, d, z, index=i) for i in range(3)]
    m = summarize_streams(res, seed=3, resamples=20)["pooled"]
    assert np.isclose(m["dq_step_error_rms_rad"], 1e-3, rtol=1e-12)
    lo, hi = m["ci95"]["dq_step_error_rms_rad"]
    assert np.isclose(lo, 1e-3, rtol=1e-12) and np.isclose(hi, 1e-3, rtol=1e-12)


# ----------------------------------------------------------------------------- report_ann
def test_a_baselines_worst_stream_rate_prints_in_percent():
    from experiments.report_ann import format_compare

    m = {"teacher": "rives", "tasks": 4, "convergence_rate": 1.0,
         "teacher_convergence_rate": 1.0, "dq_step_error_rms_rad": 1e-6,
         "dq_step_error_max_rad": 2e-6,
         "dq_step_error_by_joint": {"median_abs_rad": [0.0] * 6,
                                    "within_chapter_fraction": [1.0] * 6},
         "dq_label_error_rms_rad": None, "dq_label_error_max_rad": None,
         "joint_traj_diff_median_rad": 0.0, "checkpoint_generation_time_s": None,
         "checkpoint_train_time_s": None,
         "baselines": {"mean_gain": {"convergence_rate": 0.75,
                                     "worst_stream": {"convergence_rate": 1.0},
                                     "dq_step_error_rms_rad": 1e-3,
                                     "joint_traj_diff_median_rad": 2e-3}},
         "displacement_sweep": {}, "drake_case_study": {}}
    line = next(s for s in format_compare(m).split("\n") if s.startswith("baseline"))
    assert "converged 75.0% (worst stream 100%)" in line


# ----------------------------------------------------------------------------- montecarlo
def test_a_linear_targets_heading_covers_the_whole_circle(kin):
    """A linear target keeps its speed in a uniform random heading in the desired image
    plane: over 200 trials, about 1 / (2 pi) of the headings fall in [0, 1) rad."""
    from experiments.montecarlo.trials import _draw_motion

    s0 = load_scenario("case_study")
    s0.target.motion = "linear"
    s0.target.velocity_mps = [0.02, 0.0, 0.0]
    R_WCd = kin.X_WC(np.asarray(s0.task.desired_q, float))[:3, :3]
    heading = []
    for trial in range(200):
        s = copy.deepcopy(s0)
        _draw_motion(s, 7, trial, kin)
        v_C = R_WCd.T @ np.asarray(s.target.velocity_mps)
        assert np.isclose(np.linalg.norm(v_C), 0.02, rtol=1e-12)
        assert abs(v_C[2]) < 1e-12  # in the image plane
        heading.append(np.arctan2(v_C[1], v_C[0]) % (2 * np.pi))
    low = np.mean(np.asarray(heading) < 1.0)
    assert 0.08 < low < 0.25, low  # 1 / (2 pi) = 0.159


# ----------------------------------------------------------------------------- training
def test_the_code_version_is_text():
    """The provenance's code version is a str (a JSON string in compare.json), in a git
    checkout as outside one."""
    from experiments.training.patterns import code_version

    v = code_version()
    assert isinstance(v, str) and v
