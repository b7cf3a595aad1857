"""Known answers of `run.py montecarlo`, end to end through its `main`: the statistics of a
hand-made set of trials (per configuration and per controller, never pooled across the
configurations), the CSV and JSON rows, and `--resume` of a several-controller,
several-configuration run from a partial or damaged trials.jsonl."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest

from experiments import montecarlo as mc

INF = float("inf")
A, B = "faults.pixel_noise_px=0", "faults.pixel_noise_px=1"
CONTROLLERS = ("ibvs", "rives", "ann")
# The hand-made trials: (config, controller, trial) -> (status, converged, true final error
# px, iterations, time to converge s, faults, nan). The measured error is true + 0.5 px.
TABLE = {
    (A, "ibvs", 0): ("converged", True, 0.1, 50, 1.0, {}, False),
    (A, "ibvs", 1): ("converged", True, 0.3, 70, 1.4, {"singular": 0.25}, False),
    (A, "ibvs", 2): ("converged", True, 0.2, 60, 1.2, {}, False),
    (B, "ibvs", 0): ("converged", True, 0.4, 80, 1.6, {}, False),
    (B, "ibvs", 1): ("not_converged", False, 2.5, None, None, {}, False),
    (B, "ibvs", 2): ("target_lost", False, INF, None, None, {"target_lost": 0.5}, False),
    (A, "rives", 0): ("converged", True, 0.05, 90, 1.8, {}, False),
    (A, "rives", 1): ("exception", False, None, None, None, {}, False),
    (A, "rives", 2): ("converged", True, 0.15, 100, 2.0, {}, False),
    (B, "rives", 0): ("converged", False, 1.5, 95, 1.9, {}, False),  # measured < 1, true > 1
    (B, "rives", 1): ("converged", True, 0.25, 110, 2.2, {}, False),
    (B, "rives", 2): ("nonfinite", False, INF, None, None, {"nonfinite": 0.3}, True),
    (A, "ann", 0): ("converged", True, 0.6, 40, 0.8, {}, False),
    (A, "ann", 1): ("converged", True, 0.7, 42, 0.84, {}, False),
    (A, "ann", 2): ("converged", True, 0.8, 44, 0.88, {}, False),
    (B, "ann", 0): ("converged", True, 0.9, 45, 0.9, {}, False),
    (B, "ann", 1): ("diverged", False, 50.0, None, None, {}, False),
    (B, "ann", 2): ("not_converged", True, 0.95, None, None, {}, False),  # truly below 1 px
}
# The answers, by hand from TABLE (medians of 3 or 6 values, p50/p95 as the value at the
# ceil(q n)-th place of the sorted list, a missing error counting as inf).
PER_CONFIG = {
    (A, "ibvs"): dict(trials=3, converged=3, rate=1.0, p50=0.2, p95=0.3, its=60.0, t=1.2),
    (B, "ibvs"): dict(trials=3, converged=1, rate=1 / 3, p50=2.5, p95=INF, its=80.0, t=1.6,
                      failures={"not_converged": 1, "target_lost": 1}),
    (A, "rives"): dict(trials=3, converged=2, rate=2 / 3, p50=0.15, p95=INF, its=95.0, t=1.9,
                       failures={"exception": 1}, exceptions=1),
    (B, "rives"): dict(trials=3, converged=1, rate=1 / 3, p50=1.5, p95=INF, its=110.0, t=2.2,
                       failures={"nonfinite": 1, "true_error_above_threshold": 1}, nan=1),
    (A, "ann"): dict(trials=3, converged=3, rate=1.0, p50=0.7, p95=0.8, its=42.0, t=0.84),
    (B, "ann"): dict(trials=3, converged=2, rate=2 / 3, p50=0.95, p95=50.0, its=45.0, t=0.9,
                     failures={"diverged": 1}),
}
POOLED = {  # per controller over both configurations
    "ibvs": dict(trials=6, converged=4, rate=4 / 6, p50=0.3, p95=INF, its=65.0, t=1.3,
                 failures={"not_converged": 1, "target_lost": 1}),
    "rives": dict(trials=6, converged=3, rate=3 / 6, p50=0.25, p95=INF, its=100.0, t=2.0,
                  failures={"exception": 1, "nonfinite": 1, "true_error_above_threshold": 1},
                  exceptions=1, nan=1),
    "ann": dict(trials=6, converged=5, rate=5 / 6, p50=0.8, p95=50.0, its=43.0, t=0.86,
                failures={"diverged": 1}),
}


@pytest.fixture(scope="module", autouse=True)
def _all_is_the_hand_tables_controllers():
    """`--controller all` runs every registered law; these tests' trials cover three."""
    import experiments.montecarlo.cli as mc_cli

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mc_cli, "CONTROLLERS", CONTROLLERS)
        yield


def hand_row(config: str, controller: str, trial: int) -> dict:
    status, conv, err, its, t, faults, nan = TABLE[(config, controller, trial)]
    row = {"config": config, "sweep_key": "faults.pixel_noise_px",
           "sweep_value": int(config[-1]), "controller": controller, "trial": trial,
           "status": status, "converged": conv, "wall_time_s": 0.01,
           "message": f"{status} ({controller} {trial})"}
    if status == "exception":
        return row
    row.update(final_true_error_px=err, final_error_px=err + 0.5, iterations=its,
               time_to_converge_s=t, faults=faults, nan=nan, initial_error_px=100.0 + trial,
               torque_saturation_fraction=0.0, desired_q=[0.5, -1.25, 2.0, 0.0, 0.125, -3.0])
    return row


def fake_trial(calls: list):
    def run_trial(job):
        calls.append((job.config.label, job.controller, job.trial))
        return hand_row(job.config.label, job.controller, job.trial)
    return run_trial


ARGS = ["--kinematic", "--controller", "all", "--trials", "3", "--seed", "1",
        "--sweep", "faults.pixel_noise_px=0,1", "--workers", "1", "--quiet"]


def _json(x: float) -> float | str:
    return "inf" if x == INF else pytest.approx(x, abs=1e-12)  # summary.json: inf as "inf"


def assert_stats(st: dict, want: dict) -> None:
    assert st["trials"] == want["trials"] and st["converged"] == want["converged"]
    assert st["convergence_rate"] == pytest.approx(want["rate"], abs=1e-12)
    assert st["final_error_px_p50"] == _json(want["p50"])
    assert st["final_error_px_p95"] == _json(want["p95"])
    assert st["iterations_to_converge_median"] == pytest.approx(want["its"], abs=1e-12)
    assert st["time_to_converge_s_median"] == pytest.approx(want["t"], abs=1e-12)
    assert st["failures"] == want.get("failures", {})
    assert st["nan_count"] == want.get("nan", 0)
    assert st["uncaught_exceptions"] == want.get("exceptions", 0)


def check_hand_summary(out) -> None:
    s = json.loads((out / "summary.json").read_text())
    assert [c["label"] for c in s["configs"]] == [A, B]
    assert [c["sweep_value"] for c in s["configs"]] == [0, 1]
    for cfg in s["configs"]:
        assert sorted(cfg["controllers"]) == sorted(CONTROLLERS)
        for c, st in cfg["controllers"].items():
            assert_stats(st, PER_CONFIG[(cfg["label"], c)])
    for c in CONTROLLERS:
        assert_stats(s["controllers"][c], POOLED[c])
    assert s["configs"][1]["controllers"]["ibvs"]["fault_flags"] == {"target_lost": 1}
    assert s["controllers"]["ibvs"]["fault_flags"] == {"singular": 1, "target_lost": 1}
    # measured errors are true + 0.5: ibvs over both configs 0.6, 0.7, 0.8, 0.9, 3.0, inf
    assert s["controllers"]["ibvs"]["measured_final_error_px_p50"] == pytest.approx(0.8)
    # The file holds the infinite p95 as the string "inf"; read_summary gives the float back
    # and the table made from it prints "inf" in the p95 column, as the run's own table.
    assert '"final_error_px_p95": "inf"' in (out / "summary.json").read_text()
    back = mc.read_summary(out / "summary.json")
    assert back["controllers"]["ibvs"]["final_error_px_p95"] == INF
    assert back["controllers"]["ann"]["final_error_px_p95"] == pytest.approx(50.0)
    assert back["configs"][0]["label"] == A
    from experiments.report_montecarlo import format_table

    row = next(x for x in format_table(back).splitlines() if x.startswith("ibvs"))
    assert row.split()[4] == "inf"
    assert format_table(s) == format_table(back)


def test_the_summary_of_known_trials_per_configuration_and_controller(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(mc.judge, "run_trial", fake_trial(calls))
    out = tmp_path / "mc"
    assert mc.main([*ARGS, "--out", str(out)]) == 0
    assert sorted(calls) == sorted(TABLE)  # every trial once, nothing else
    check_hand_summary(out)


def test_the_csv_and_json_rows_of_known_trials(tmp_path, monkeypatch):
    monkeypatch.setattr(mc.judge, "run_trial", fake_trial([]))
    out = tmp_path / "mc"
    assert mc.main([*ARGS, "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert list(rows[0]) == list(mc.CSV_FIELDS)
    # sorted by (config, controller, trial); controllers alphabetically
    assert [(r["config"], r["controller"], r["trial"]) for r in rows] == [
        (cfg, c, str(i)) for cfg in (A, B) for c in sorted(CONTROLLERS) for i in range(3)]
    by = {(r["config"], r["controller"], int(r["trial"])): r for r in rows}
    r = by[(A, "ibvs", 1)]
    assert r["status"] == "converged" and r["converged"] == "True"
    assert float(r["final_true_error_px"]) == 0.3 and float(r["final_error_px"]) == 0.8
    assert r["iterations"] == "70" and r["faults"] == "singular@0.250"
    assert r["desired_q"] == "0.5 -1.25 2 0 0.125 -3" and r["sweep_value"] == "0"
    assert r["initial_error_px"] == "101.0" and r["message"] == "converged (ibvs 1)"
    assert by[(B, "rives", 2)]["nan"] == "True" and by[(B, "ibvs", 2)]["final_error_px"] == "inf"
    assert by[(A, "rives", 1)]["final_true_error_px"] == ""  # the exception row has none
    # trials.jsonl holds each row as it was made (inf kept), one JSON object a line
    stream = [json.loads(x) for x in (out / mc.STREAM_NAME).read_text().splitlines()]
    assert len(stream) == 18
    got = {(x["config"], x["controller"], x["trial"]): x for x in stream}
    for key in TABLE:
        assert got[key] == hand_row(*key)


def _hand_stream(out, keys) -> None:
    (out / mc.STREAM_NAME).write_text("".join(json.dumps(hand_row(*k)) + "\n" for k in keys))


def test_resume_from_a_hand_made_stream_runs_nothing_and_gives_the_hand_answers(
        tmp_path, monkeypatch):
    out = tmp_path / "mc"
    monkeypatch.setattr(mc.judge, "run_trial", fake_trial([]))
    assert mc.main([*ARGS, "--out", str(out)]) == 0  # makes the folder and run.json
    for f in ("summary.json", "trials.csv"):
        (out / f).unlink()
    _hand_stream(out, sorted(TABLE, key=lambda k: (k[2], k[1], k[0])))  # any order
    calls = []
    monkeypatch.setattr(mc.judge, "run_trial", fake_trial(calls))
    assert mc.main([*ARGS, "--out", str(out), "--resume"]) == 0
    assert calls == []
    check_hand_summary(out)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A real (kinematic) run of 3 controllers x 2 configurations x 2 trials."""
    out = tmp_path_factory.mktemp("ref") / "mc"
    args = ["--kinematic", "--controller", "all", "--trials", "2", "--seed", "3",
            "--sweep", "faults.pixel_noise_px=0,1", "--workers", "1", "--quiet"]
    assert mc.main([*args, "--out", str(out)]) == 0
    return out, args


def _stream(out) -> list[str]:
    return (out / mc.STREAM_NAME).read_text().splitlines(keepends=True)


def _key(line: str) -> tuple:
    r = json.loads(line)
    return r["config"], r["controller"], r["trial"]


def _strip(out) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"}
            for r in csv.DictReader((out / "trials.csv").open())]


def _stats(out) -> dict:
    s = json.loads((out / "summary.json").read_text())
    drop = set(mc.VOLATILE_STATS)
    return {"controllers": {c: {k: v for k, v in st.items() if k not in drop}
                            for c, st in s["controllers"].items()},
            "configs": [{c: {k: v for k, v in st.items() if k not in drop}
                         for c, st in cfg["controllers"].items()} for cfg in s["configs"]]}


def _counting(monkeypatch) -> list:
    ran, real = [], mc.judge.run_trial

    def counting(job):
        ran.append((job.config.label, job.controller, job.trial))
        return real(job)

    monkeypatch.setattr(mc.judge, "run_trial", counting)
    return ran


def test_resume_of_several_controllers_and_configurations_redoes_exactly_the_missing(
        reference, tmp_path, monkeypatch):
    ref, args = reference
    lines = _stream(ref)
    assert len(lines) == 12
    keys = [_key(x) for x in lines]
    # drop one trial of another controller at each configuration, keep the rest shuffled,
    # and leave the write of one more torn
    dropped = {k for k in keys if k in {(A, "rives", 0), (B, "ann", 1), (B, "ibvs", 0)}}
    torn = next(x for x in lines if _key(x) == (A, "ann", 1))
    kept = [x for x in reversed(lines) if _key(x) not in dropped and x is not torn]
    out = tmp_path / "mc"
    shutil.copytree(ref, out)
    (out / "summary.json").unlink()
    (out / mc.STREAM_NAME).write_text("".join(kept) + torn[: len(torn) // 2])
    ran = _counting(monkeypatch)
    assert mc.main([*args, "--out", str(out), "--resume"]) == 0
    assert sorted(ran) == sorted(dropped | {(A, "ann", 1)})
    after = [_key(x) for x in _stream(out)]
    assert sorted(after) == sorted(keys)  # each trial exactly once
    assert _strip(out) == _strip(ref)
    assert _stats(out) == _stats(ref)


def test_resume_counts_a_duplicated_trial_once(reference, tmp_path, monkeypatch, capsys):
    ref, args = reference
    lines = _stream(ref)
    out = tmp_path / "mc"
    shutil.copytree(ref, out)
    (out / mc.STREAM_NAME).write_text("".join(lines + lines[3:5]))  # two rows written twice
    ran = _counting(monkeypatch)
    assert mc.main([*args, "--out", str(out), "--resume"]) == 0
    assert ran == []
    assert "duplicate" in capsys.readouterr().err
    assert _stats(out) == _stats(ref)
    assert _strip(out) == _strip(ref)
    assert sorted(_key(x) for x in _stream(out)) == sorted(_key(x) for x in lines)


def test_resume_refuses_a_stream_with_a_trial_of_another_controller(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["--kinematic", "--controller", "ibvs", "--trials", "2", "--workers", "1",
            "--quiet", "--out", str(out)]
    assert mc.main(args) == 0
    lines = _stream(out)
    other = json.loads(lines[0])
    other["controller"] = "rives"
    (out / mc.STREAM_NAME).write_text("".join(lines) + json.dumps(other) + "\n")
    before = (out / mc.STREAM_NAME).read_text()
    assert mc.main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "holds trials this run does not have" in err and "baseline|rives|0" in err
    assert (out / mc.STREAM_NAME).read_text() == before  # nothing is thrown away


@pytest.mark.parametrize(("damage", "message"), [
    (lambda lines: [lines[0], "{not json\n", *lines[1:]], r"trials\.jsonl:2: not a JSON line"),
    (lambda lines: [lines[0], '{"trial": 1, "config": "baseline"}\n', *lines[1:]],
     r"trials\.jsonl:2: not a trial row \(no 'controller', 'status'\)"),
    (lambda lines: [lines[0], "[1, 2]\n", *lines[1:]], r"trials\.jsonl:2: not a trial row"),
    (lambda lines: [lines[0].replace('"trial":0', '"trial":"zero"'), *lines[1:]],
     r"trials\.jsonl:1: trial 'zero' is not a trial index"),
])
def test_resume_names_a_damaged_line(tmp_path, capsys, damage, message):
    import re

    out = tmp_path / "mc"
    args = ["--kinematic", "--controller", "ibvs", "--trials", "2", "--workers", "1",
            "--quiet", "--out", str(out)]
    assert mc.main(args) == 0
    (out / mc.STREAM_NAME).write_text("".join(damage(_stream(out))))
    assert mc.main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert "Traceback" not in err


def test_a_stream_cut_after_its_last_complete_line_loses_nothing(reference, tmp_path,
                                                                 monkeypatch):
    """A kill between two trials leaves whole lines only: every one of them is kept."""
    ref, args = reference
    out = tmp_path / "mc"
    shutil.copytree(ref, out)
    lines = _stream(ref)
    (out / mc.STREAM_NAME).write_text("".join(lines[:7]))
    ran = _counting(monkeypatch)
    assert mc.main([*args, "--out", str(out), "--resume"]) == 0
    assert sorted(ran) == sorted(_key(x) for x in lines[7:])
    assert _stats(out) == _stats(ref)
    assert math.isfinite(json.loads((out / "summary.json").read_text())["meta"]["wall_time_s"])


def test_the_sweep_figure_and_table_show_each_configuration_apart(tmp_path, monkeypatch):
    from experiments.report_montecarlo import figure_success_vs_sweep

    monkeypatch.setattr(mc.judge, "run_trial", fake_trial([]))
    out = tmp_path / "mc"
    # the sweep values given out of order: the figure still plots them in x order
    args = [a if a != "faults.pixel_noise_px=0,1" else "faults.pixel_noise_px=1,0" for a in ARGS]
    assert mc.main([*args, "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert [c["label"] for c in s["configs"]] == [B, A]
    fig = figure_success_vs_sweep(s, "faults.pixel_noise_px")
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    for c in CONTROLLERS:
        np.testing.assert_array_equal(lines[c].get_xdata(), [0.0, 1.0])
        np.testing.assert_allclose(lines[c].get_ydata(),
                                   [100 * PER_CONFIG[(A, c)]["rate"],
                                    100 * PER_CONFIG[(B, c)]["rate"]], rtol=1e-12)
    text = (out / "summary.txt").read_text()
    pooled, *sections = text.split("\n\n")
    assert "all configurations pooled" in pooled
    assert [sec.splitlines()[0] for sec in sections] == [f"[{B}]", f"[{A}]"]
    for sec, label in zip(sections, (B, A), strict=True):
        rows = {ln.split()[0]: ln.split() for ln in sec.splitlines()[2:]
                if ln.split() and ln.split()[0] in CONTROLLERS}
        for c in CONTROLLERS:  # trials, conv % in the table's columns
            assert rows[c][1] == "3"
            assert rows[c][2] == f"{100 * PER_CONFIG[(label, c)]['rate']:.1f}%"
