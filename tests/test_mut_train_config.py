"""The training config's range checks at their stated edges, and the small pieces of the
training pipeline, by hand (experiments.training.train). Each range is the one its error
message states. Written against surviving mutants of experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from dotted import with_fields

from experiments.sampling import TaskRanges
from experiments.training.train import (
    TrainConfig,
    _joint_box,
    _range,
    _worker_cpu,
    check_config,
)
from simulation.scenario import Scenario


def cfg_with(**kw) -> TrainConfig:
    return with_fields(TrainConfig(), kw, sep="__")


CASES = [  # (key named, [accepted], [refused]) as {attribute path: value}
    ("seed", [{"seed": 0}, {"seed": 2**32 - 1}], [{"seed": -1}, {"seed": 2**32}]),
    ("form", [{"form": "chapter"}, {"form": "factored"}], [{"form": "joint"}]),
    ("patterns", [{"patterns": 2}, {"patterns": 10**6}], [{"patterns": 1},
                                                          {"patterns": 10**6 + 1}]),
    ("steps", [{"steps": 2}, {"steps": 10_000}], [{"steps": 1}, {"steps": 10_001}]),
    ("workers", [{"workers": 1}, {"workers": 256}], [{"workers": 0}, {"workers": 257}]),
    ("noise/noise_fraction", [{"noise": 0.0}, {"noise_fraction": 0.0},
                              {"noise_fraction": 1.0}],
     [{"noise": -0.01}, {"noise_fraction": -0.01}, {"noise_fraction": 1.01}]),
    ("networks.hidden", [{"networks__hidden": [1]}],
     [{"networks__hidden": []}, {"networks__hidden": [64, 0]}]),
    ("networks.joint_hidden", [{"networks__joint_hidden": [3, 1]}],
     [{"networks__joint_hidden": []}, {"networks__joint_hidden": [-1]}]),
    ("networks.activation", [{"networks__activation": "silu"},
                             {"networks__activation": "gelu"}],
     [{"networks__activation": "relu6"}]),
    ("networks.joint_samples/augment/state_jitter_px",
     [{"networks__joint_samples": 1}, {"networks__augment": 0},
      {"networks__state_jitter_px": 0.0}],
     [{"networks__joint_samples": 0}, {"networks__augment": -1},
      {"networks__state_jitter_px": -0.1}]),
    ("networks.dropout_fraction", [{"networks__dropout_fraction": 0.0},
                                   {"networks__dropout_fraction": 1.0}],
     [{"networks__dropout_fraction": -0.01}, {"networks__dropout_fraction": 1.01}]),
    ("networks", [{"networks__epochs": 1}, {"networks__joint_epochs": 1},
                  {"networks__batch_size": 1}, {"networks__lr": 1e-9},
                  {"networks__lr_min": 0.0}],
     [{"networks__epochs": 0}, {"networks__joint_epochs": 0}, {"networks__batch_size": 0},
      {"networks__lr": 0.0}, {"networks__lr_min": -1e-9}]),
    ("optim.val_fraction", [{"optim__val_fraction": 1e-6}, {"optim__val_fraction": 0.999}],
     [{"optim__val_fraction": 0.0}, {"optim__val_fraction": 1.0}]),
    ("optim.dtype", [{"optim__dtype": "float64"}, {"optim__dtype": "float32"}],
     [{"optim__dtype": "float16"}]),
]


@pytest.mark.parametrize("key,ok,bad", CASES, ids=[c[0] for c in CASES])
def test_each_training_check_accepts_its_edges_and_refuses_past_them(key, ok, bad):
    for kw in ok:
        check_config(cfg_with(**kw), "t.yaml")
    for kw in bad:
        with pytest.raises(ValueError) as e:
            check_config(cfg_with(**kw), "t.yaml")
        assert str(e.value).startswith(f"t.yaml: '{key}' "), (kw, str(e.value))


def test_the_ood_range_of_a_network_is_min_max_mean_and_std_per_column():
    x = np.array([[0.0, 5.0, 1.0], [2.0, 5.0, 3.0], [4.0, 5.0, 5.0]])
    lo, hi, mean, std = _range(x)
    assert lo == [0.0, 5.0, 1.0] and hi == [4.0, 5.0, 5.0] and mean == [2.0, 5.0, 3.0]
    # a constant column gets std 1 (no division by zero when inputs are z-scored)
    np.testing.assert_allclose(std, [np.sqrt(8 / 3), 1.0, np.sqrt(8 / 3)])


def test_the_workers_cpu_is_the_last_report_per_process_without_this_one():
    me = os.getpid()
    jobs = [(101, 1.0), (101, 2.5), (102, 0.5), (me, 9.0), (101, 2.0), ("102", 0.75)]
    assert _worker_cpu(jobs) == pytest.approx(2.5 + 0.75)
    assert _worker_cpu([]) == 0.0


def test_the_joint_box_is_the_posture_range_plus_the_scaled_displacement_within_limits(kin):
    base = Scenario()
    r = TaskRanges()
    lo, hi = _joint_box(base, r, 2.0, kin)
    q0 = np.asarray(base.task.desired_q)
    half = np.asarray(r.posture_range_rad) + 2.0 * np.asarray(r.displacement_rad)
    lim = np.deg2rad([[-160, 160], [-45, 225], [-225, 45], [-110, 170], [-100, 100],
                      [-266, 266]])
    np.testing.assert_allclose(lo, np.maximum(q0 - half, lim[:, 0] + 0.05))
    np.testing.assert_allclose(hi, np.minimum(q0 + half, lim[:, 1] - 0.05))
    # a huge scale is clipped 0.05 rad inside every limit
    lo, hi = _joint_box(base, r, 1e3, kin)
    np.testing.assert_allclose(lo, lim[:, 0] + 0.05)
    np.testing.assert_allclose(hi, lim[:, 1] - 0.05)


def test_any_law_may_teach_and_another_name_is_refused():
    for name in ("rives", "ibvs", "pbvs", "ibvs2half", "partitioned"):
        check_config(cfg_with(teacher=name), "t.yaml")
    with pytest.raises(ValueError, match=r"^t\.yaml: teacher 'ibvs3' is not one of"):
        check_config(cfg_with(teacher="ibvs3"), "t.yaml")
