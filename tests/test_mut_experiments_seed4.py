"""Tests for the killable survivors of experiments/' held-out mutation sample of seed 4
(docs/mutation.md), written after that sample was measured (so not in its figure): the
printed and recorded outputs they change, against values worked out by hand."""

from __future__ import annotations

import json

import numpy as np
from study_records import compare_metrics

from common import seeds


def test_a_checkpoint_without_recorded_streams_was_trained_on_the_two_training_streams():
    """A checkpoint whose provenance predates `train_tasks` (the shipped ones did) is taken
    as trained on the teacher and the noisy streams, so compare refuses those two."""
    from experiments.evaluation import held_out_streams, training_streams

    both = {seeds.TRAIN_TEACHER_STREAM, seeds.TRAIN_NOISY_STREAM}
    assert training_streams({}) == both
    assert training_streams({"train_tasks": {}}) == both
    assert training_streams({"train_tasks": {"streams": [5, "6"]}}) == {5, 6}
    assert held_out_streams(2, {}) == [seeds.eval_stream(0), seeds.eval_stream(1)]


def test_the_displacement_lines_print_each_rate_in_percent():
    from experiments.report_ann import format_compare

    m = compare_metrics(displacement_sweep={
        "0.5": {"convergence_rate": 1.0, "teacher_convergence_rate": 0.25},
        "3.0": {"convergence_rate": 0.75, "teacher_convergence_rate": 1.0}})
    lines = format_compare(m).split("\n")
    assert lines[-2:] == ["displacement x0.5   network 100%, teacher 25%",
                          "displacement x3.0   network 75%, teacher 100%"]


def test_the_phase_table_counts_a_phase_0_teacher_as_phase_3():
    """IBVS-like teachers report phase 0: their iterations are the table's phase 3 (the
    docstring), with the max-over-joints |dq_net - dq_teacher| of each iteration."""
    from experiments.report_ann import phase_error_table

    dq_t = np.zeros((4, 6))
    dq_n = np.zeros((4, 6))
    dq_n[:, 2] = [1e-3, -2e-3, 3e-3, 4e-3]
    r0 = {"dq_net": dq_n, "dq_teacher": dq_t, "phase_teacher": np.array([0, 0, 0, 0.0])}
    r1 = {"dq_net": dq_n[:3], "dq_teacher": dq_t[:3], "phase_teacher": np.array([1, 2, 2.0])}
    t = phase_error_table([r0, r1], n_iter=5)
    assert sorted(t) == [1, 2, 3]
    nan = np.nan
    np.testing.assert_array_equal(t[3], [[1e-3, 2e-3, 3e-3, 4e-3, nan], [nan] * 5])
    np.testing.assert_array_equal(t[1], [[nan] * 5, [1e-3, nan, nan, nan, nan]])
    np.testing.assert_array_equal(t[2], [[nan] * 5, [nan, 2e-3, 3e-3, nan, nan]])


def test_the_calibration_report_names_its_method_and_the_command_its_outputs(tmp_path,
                                                                             capsys):
    from experiments.calibrate import main

    out = tmp_path / "cal"
    assert main(["--poses", "6", "--trials", "1", "--method", "dlt", "--noise", "0.1",
                 "--out", str(out), "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    first = (out / "calibration.txt").read_text().splitlines()[0]
    assert first == "calibration of case_study: 6 views, noise 0.1 px, method dlt"
    assert first in lines
    assert lines[-1] == f"outputs    {out}/"


def test_a_runs_log_holds_the_desired_features(tmp_path):
    from experiments.runner import run_scenario
    from models.kinematics import PumaKinematics
    from simulation.build import resolve_task
    from simulation.scenario import load_scenario

    s = load_scenario("case_study", ["duration_s=0.06"])
    run_scenario(s, "case_study", tmp_path, progress=False, figures=False)
    logs = np.load(tmp_path / "log.npz")
    task = resolve_task(s, PumaKinematics())
    # the desired view: the marks projected from the desired posture (the task's own)
    np.testing.assert_allclose(logs["uv_desired"], task.uv_desired, atol=1e-9)
    assert logs["uv_desired"].shape == (8, 2)


def test_a_sweep_value_may_hold_an_equals_sign():
    """Output folders of this project hold '=' (case_study__controller.name=rives): a path
    swept as a value keeps it."""
    from experiments.montecarlo.cli import parse_sweep

    assert parse_sweep("controller.ann.checkpoint=out/a__x=1/ann.pt,b.pt") == (
        "controller.ann.checkpoint", ["out/a__x=1/ann.pt", "b.pt"])


def test_recorded_states_hold_the_normalized_f_as_nine_numbers(kin):
    """record_states' Fn is (frames, 9) (its docstring): RIVES's normalized F, unit
    Frobenius norm, flattened row by row."""
    from experiments.training.patterns import record_states
    from simulation.build import make_law, resolve_task
    from simulation.scenario import load_scenario

    s = load_scenario("rives")
    task = resolve_task(s, kin)
    S = {k: np.array(v) for k, v in record_states(task, make_law(s, task, kin), kin, 6,
                                                  False).items()}
    assert S["Fn"].shape == (6, 9) and S["has_Fn"].all()
    np.testing.assert_allclose(np.linalg.norm(S["Fn"], axis=1), 1.0, atol=1e-9)
    assert json.dumps(S["frame"].tolist()) == "[0, 1, 2, 3, 4, 5]"



def test_summary_json_round_trips_every_nonfinite_float(tmp_path):
    """summary.json is plain JSON: nan, +inf and -inf as text, read back as the floats."""
    import math

    from experiments.montecarlo.stream import encode_summary, read_summary

    s = {"a": float("-inf"), "b": [1.5, float("inf"), {"c": float("nan")}]}
    enc = encode_summary(s)
    assert enc["a"] == "-inf" and enc["b"][1] == "inf" and enc["b"][2]["c"] == "nan"
    p = tmp_path / "summary.json"
    p.write_text(json.dumps(enc, allow_nan=False))  # no bare NaN or Infinity in the file
    back = read_summary(p)
    assert back["a"] == -math.inf and back["b"][:2] == [1.5, math.inf]
    assert math.isnan(back["b"][2]["c"])


def test_montecarlo_seed_is_one_32_bit_word(capsys):
    """--seed in [0, 2^32): its edges accepted, one past each refused with exit 2 naming it."""
    from experiments.montecarlo.cli import parse_args

    assert parse_args(["--seed", "0"]).seed == 0
    assert parse_args(["--seed", str(2**32 - 1)]).seed == 2**32 - 1
    for bad in ("-1", str(2**32)):
        try:
            parse_args(["--seed", bad])
        except SystemExit as e:
            assert e.code == 2
        else:
            raise AssertionError(f"--seed {bad} was accepted")
        assert f"argument --seed: must be in [0, 2^32), got {bad}" in capsys.readouterr().err


def test_the_live_view_host_is_an_address_of_this_machine():
    """--meshcat-host's check binds a socket there: loopback (v4, and v6 where the machine
    has it) is accepted as the address, TEST-NET-1's 192.0.2.1 (RFC 5737: never a host's)
    is refused with an argparse error naming it."""
    import argparse
    import socket

    from experiments.cli import meshcat_host_arg

    assert meshcat_host_arg(" 127.0.0.1 ") == "127.0.0.1"
    assert meshcat_host_arg("localhost") == "localhost"
    if socket.has_ipv6:
        try:
            with socket.socket(socket.AF_INET6) as s:
                s.bind(("::1", 0))
            v6 = True
        except OSError:
            v6 = False
        if v6:
            assert meshcat_host_arg("::1") == "::1"
    try:
        meshcat_host_arg("192.0.2.1")
    except argparse.ArgumentTypeError as e:
        assert "'192.0.2.1' is not an address of this machine" in str(e)
    else:
        raise AssertionError("192.0.2.1 was accepted")


def test_the_fit_anneals_the_learning_rate_from_lr_to_lr_min(monkeypatch):
    """fit_gain's schedule: epoch e of E runs at lr_min + (lr - lr_min)(1 + cos(pi e / E))/2
    (cosine annealing to the floor lr_min), read from the optimizer at each step."""
    import math
    from types import SimpleNamespace

    import torch

    from controllers.ann.network import GainNet
    from experiments.training.fit import fit_gain

    seen = []

    class RecordingAdam(torch.optim.Adam):
        def step(self, *a, **k):
            seen.append(self.param_groups[0]["lr"])
            return super().step(*a, **k)

    monkeypatch.setattr(torch.optim, "Adam", RecordingAdam)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(16, 2))
    y = rng.normal(size=(16, 2, 1))
    torch.manual_seed(0)
    net = GainNet(2, 2, 1, hidden=[4], activation="tanh").double()
    fit_gain(net, x, y, np.zeros(16, bool), SimpleNamespace(batch_size=16, lr=0.3, lr_min=0.1),
             4, seed=1, label="t", threads=1)
    want = [0.1 + 0.2 * (1 + math.cos(math.pi * e / 4)) / 2 for e in range(4)]
    np.testing.assert_allclose(seen, want, rtol=1e-12)  # one batch an epoch
