"""Hand-made records of the studies' own formats, for the tests of what reads them.

- `eval_result`: one held-out task's result as experiments.evaluation.eval_job returns it;
- `compare_metrics`: compare.json's summary as experiments.report_ann.format_compare reads it.
"""

from __future__ import annotations

import numpy as np


def eval_result(stream: int, dq_net, dq_teacher, index: int = 0) -> dict:
    """A converged task of stream `stream` whose network and teacher steps are dq_net and
    dq_teacher (K, 6) rad; joint trajectories their cumulative sums."""
    dq_net, dq_teacher = np.asarray(dq_net, float), np.asarray(dq_teacher, float)
    return {"index": index, "stream": stream, "err_net": np.array([5.0, 0.1]),
            "status_net": "converged", "err_teacher": np.array([5.0, 0.1]),
            "status_teacher": "converged", "converge_px": 1.0,
            "dq_net": dq_net, "dq_teacher": dq_teacher,
            "q_net": np.cumsum(dq_net, axis=0), "q_teacher": np.cumsum(dq_teacher, axis=0),
            "label_err": dq_net - dq_teacher, "ood_max": 0.0, "ood_frames": 0}


def compare_metrics(**extra) -> dict:
    """A RIVES-taught network's compare summary of 4 tasks (every figure converged, tiny
    step errors), with `extra` keys added or replaced (e.g. displacement_sweep, baselines)."""
    m = {"teacher": "rives", "tasks": 4, "convergence_rate": 1.0,
         "teacher_convergence_rate": 1.0, "dq_step_error_rms_rad": 1e-6,
         "dq_step_error_max_rad": 2e-6,
         "dq_step_error_by_joint": {"median_abs_rad": [0.0] * 6,
                                    "within_chapter_fraction": [1.0] * 6},
         "dq_label_error_rms_rad": None, "dq_label_error_max_rad": None,
         "joint_traj_diff_median_rad": 0.0, "checkpoint_generation_time_s": None,
         "checkpoint_train_time_s": None, "displacement_sweep": {}, "drake_case_study": {}}
    m.update(extra)
    return m


def judged_kinematic_trial(monkeypatch, cfg, trial: int, seed: int):
    """judge.run_trial of an ibvs --kinematic trial (Monte Carlo `seed`, stop-after 0.2 s) of
    config `cfg`, with the rollout it judged recorded: (row, the trial's task, its rollout;
    None, None without a rollout)."""
    from experiments.montecarlo import judge
    from experiments.montecarlo.trials import Job
    from experiments.sampling import MONTECARLO_RANGES

    seen = {}
    real = judge._rollout

    def recording(task, law, k):
        seen["task"], seen["r"] = task, real(task, law, k)
        return seen["r"]

    monkeypatch.setattr(judge, "_rollout", recording)
    row = judge.run_trial(Job(0, "ibvs", trial, cfg, MONTECARLO_RANGES, seed, 0.2, True))
    return row, seen.get("task"), seen.get("r")
