"""tools/laws_montecarlo_figure.py: the new laws' Monte Carlo figure is drawn from result files.

Known answers: small result files written here (a summary and the trials.csv that
`run.py montecarlo` writes, through its own CSV writer) with hand-picked final errors, whose
empirical CDF is the sorted errors against 1/n, 2/n, ..., 1; a trials file that is not its
summary's run is refused by name; and on the eight stored runs docs/laws.md's table (200
trials each, its p50 / p95 final errors and settling times) is what the figure plots.
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import json
import math
import subprocess
import sys

import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest

from common.paths import PROJECT_ROOT
from experiments.montecarlo.stream import rows_to_csv

TOOL = PROJECT_ROOT / "tools" / "laws_montecarlo_figure.py"
FAULTS = ["faults.pixel_noise_px=0.5", "faults.latency_frames=1"]


@functools.cache
def _tool():
    """The script as a module (registered, as its dataclass needs)."""
    spec = importlib.util.spec_from_file_location("laws_montecarlo_figure", TOOL)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _write_run(folder, law, errors, overrides=(), p50=None, trials=None, as_folder=True,
               settle=None, meta=None):
    """A run's summary.json and trials.csv (`run.py montecarlo`'s layout, or NAME.json and
    NAME.trials.csv); an error None is a trial that failed before it measured one, a
    settling time None one that never settled; `meta` adds to the summary's meta."""
    settle = settle or [None] * len(errors)
    rows = [{"config": "baseline", "controller": law, "trial": i,
             "status": "converged" if e is not None else "exception",
             **({"final_true_error_px": e} if e is not None else {}),
             **({"true_time_to_converge_s": t} if t is not None else {})}
            for i, (e, t) in enumerate(zip(errors, settle, strict=True))]
    summary = {"meta": {"scenario": "case_study", "trials_per_config": len(errors), "seed": 0,
                        "loop": "drake", "overrides": list(overrides), **(meta or {})},
               "controllers": {law: {"trials": len(errors) if trials is None else trials,
                                     "final_error_px_p50": p50}}}
    if as_folder:
        folder.mkdir(parents=True)
        summary_path, trials_path = folder / "summary.json", folder / "trials.csv"
    else:
        folder.parent.mkdir(parents=True, exist_ok=True)
        summary_path, trials_path = folder.with_suffix(".json"), folder.with_suffix(".trials.csv")
    summary_path.write_text(json.dumps(summary))
    trials_path.write_text(rows_to_csv(rows))
    return folder if as_folder else summary_path


def _no_trials(summary_path):
    summary_path.with_suffix(".trials.csv").unlink()
    return summary_path


@pytest.fixture
def runs(tmp_path):
    """A folder run without faults and a stored NAME.json run with them (hand-picked p50s:
    the middle trial of 3; the 2nd smallest of 4, a failed trial counting as inf)."""
    a = _write_run(tmp_path / "mc_a", "pbvs", [0.3, 0.1, 0.2], p50=0.2,
                   settle=[1.2, 0.9, None])
    b = _write_run(tmp_path / "results" / "montecarlo_pbvs_faults", "pbvs",
                   [0.5, None, 0.05, 0.4], FAULTS, p50=0.4, as_folder=False,
                   settle=[0.8, None, 1.0, 0.7])
    return a, b


def test_the_command_draws_the_runs_cdfs_from_small_result_files(runs, tmp_path, capsys):
    tool = _tool()
    out = tmp_path / "fig" / "laws.png"
    assert tool.main([str(runs[0]), str(runs[1]), "--out", str(out)]) == 0
    image = matplotlib.image.imread(out)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    printed = capsys.readouterr().out
    assert "pbvs, faults" in printed and "4 trials, final error p50 0.4 px" in printed
    # settling times 0.7, 0.8, 1.0, inf: p50 the 2nd (inverted CDF), max inf
    assert "pbvs, faults" in printed and "settling time p50 0.80 s, max inf s" in printed

    fig = tool.figure([tool.load_run(r) for r in runs])
    ax, ax_t = fig.axes
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(lines) == {"pbvs (3 trials)", "pbvs, faults (4 trials)", "1.0 px"}
    np.testing.assert_allclose(lines["pbvs (3 trials)"].get_xdata(), [0.1, 0.2, 0.3])
    np.testing.assert_allclose(lines["pbvs (3 trials)"].get_ydata(), [1 / 3, 2 / 3, 1.0])
    # the failed trial sits at the right edge (1e4 px, as run.py montecarlo's own figure)
    np.testing.assert_allclose(lines["pbvs, faults (4 trials)"].get_xdata(),
                               [0.05, 0.4, 0.5, 1e4])
    np.testing.assert_allclose(lines["pbvs, faults (4 trials)"].get_ydata(),
                               [0.25, 0.5, 0.75, 1.0])
    assert lines["pbvs (3 trials)"].get_drawstyle() == "steps-post"
    assert ax.get_xscale() == "log"
    assert ax.get_title() == ("final feature error, 3/4 Drake-loop trials per law\n"
                              "(faults: pixel_noise_px=0.5, latency_frames=1)")
    # the settling times: a trial that never settled counts in n but draws no step
    steps = {ln.get_label(): ln for ln in ax_t.get_lines()}
    assert set(steps) == {"pbvs", "pbvs, faults"}
    np.testing.assert_allclose(steps["pbvs"].get_xdata(), [0.9, 1.2])
    np.testing.assert_allclose(steps["pbvs"].get_ydata(), [1 / 3, 2 / 3])
    np.testing.assert_allclose(steps["pbvs, faults"].get_xdata(), [0.7, 0.8, 1.0])
    np.testing.assert_allclose(steps["pbvs, faults"].get_ydata(), [0.25, 0.5, 0.75])
    assert steps["pbvs"].get_color() == lines["pbvs (3 trials)"].get_color()
    plt.close(fig)


def _drop_settle_column(trials_csv):
    """A trials.csv as runs made before the settling time was recorded wrote it."""
    with open(trials_csv, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    fields = [k for k in rows[0] if k != "true_time_to_converge_s"]
    with open(trials_csv, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def test_a_run_without_settling_times_draws_the_errors_alone(tmp_path):
    tool = _tool()
    a = _write_run(tmp_path / "old", "pbvs", [0.3, 0.1, 0.2], p50=0.2)
    _drop_settle_column(a / "trials.csv")
    run = tool.load_run(a)
    assert run.settle is None and run.errors == {"pbvs": [0.3, 0.1, 0.2]}
    fig = tool.figure([run])
    assert len(fig.axes) == 1
    plt.close(fig)


def test_the_title_says_when_the_final_errors_were_taken(tmp_path):
    tool = _tool()
    fixed = [_write_run(tmp_path / f"h{i}", "pbvs", [0.1], p50=0.1,
                        meta={"stop_after_converged_s": None, "duration_s": 3.0},
                        overrides=FAULTS if i else ()) for i in (0, 1)]
    assert tool.title([tool.load_run(r) for r in fixed]) == (
        "final feature error at the 3 s horizon, 1 Drake-loop trials per law\n"
        "(faults: pixel_noise_px=0.5, latency_frames=1)")
    stopped = _write_run(tmp_path / "s", "ibvs", [0.3], p50=0.3,
                         meta={"stop_after_converged_s": 0.2, "duration_s": 3.0})
    assert tool.title([tool.load_run(stopped)]).startswith(
        "final feature error once held below converge_px for 0.2 s, 1 Drake-loop")
    other = _write_run(tmp_path / "h5", "ibvs", [0.3], p50=0.3,
                       meta={"stop_after_converged_s": None, "duration_s": 5.0})
    assert tool.load_run(other).horizon == "at the 5 s horizon"
    at_once = _write_run(tmp_path / "s0", "ibvs", [0.3], p50=0.3,
                         meta={"stop_after_converged_s": 0.0, "duration_s": 3.0})
    assert tool.load_run(at_once).horizon == "once held below converge_px for 0 s"


@pytest.mark.parametrize("meta, says", [
    ({"stop_after_converged_s": 0.2, "duration_s": 3.0},
     "taken once held below converge_px for 0.2 s, those of"),
    ({"stop_after_converged_s": None, "duration_s": 5.0}, "taken at the 5 s horizon, those of"),
    ({}, "taken (not recorded), those of"),
])
def test_runs_whose_final_errors_were_taken_differently_are_refused(meta, says, tmp_path,
                                                                   capsys):
    a = _write_run(tmp_path / "a", "pbvs", [0.1], p50=0.1,
                   meta={"stop_after_converged_s": None, "duration_s": 3.0})
    b = _write_run(tmp_path / "b", "ibvs", [0.1], p50=0.1, meta=meta)
    out = tmp_path / "laws.png"
    assert _tool().main([str(a), str(b), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {b}: its final errors were ") and says in err, err
    assert f"{a} at the 3 s horizon" in err and not out.exists()


def test_the_script_runs_as_the_docs_write_it(runs, tmp_path):
    out = tmp_path / "laws.png"
    r = subprocess.run([sys.executable, str(TOOL), *map(str, runs), "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("make, says", [
    (lambda d: _write_run(d, "pbvs", [0.3, 0.1, 0.2], p50=0.2, trials=4),
     "trials.csv: 3 trials of pbvs, its summary"),
    (lambda d: _write_run(d, "pbvs", [0.3, 0.1, 0.2], p50=0.3),
     "trials.csv: the p50 final error of pbvs is 0.2, its summary"),
    (lambda d: d / "none", "mc/none: no such file"),
    (lambda d: _no_trials(_write_run(d / "x", "pbvs", [0.1], p50=0.1, as_folder=False)),
     "x.trials.csv: no such file"),
])
def test_a_run_whose_trials_are_not_its_summarys_is_refused_by_name(make, says, tmp_path,
                                                                     capsys):
    run = make(tmp_path / "mc")
    out = tmp_path / "laws.png"
    assert _tool().main([str(run), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and says in err, err
    assert not out.exists()


def test_out_must_be_a_png(runs, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _tool().main([str(runs[0]), "--out", str(tmp_path / "laws.txt")])
    assert e.value.code == 2
    assert "argument --out: " in capsys.readouterr().err


# docs/laws.md's Monte Carlo table: final error p50 / p95 (px) at the 3 s horizon
# (--stop-after none) and the true settling time p50 / p95 (s), 200 trials per law (and the
# baseline ibvs) and condition, seed 0 (the combined faults: 0.5 px noise, 5 % intrinsics,
# 1 frame latency)
LAWS_TABLE = {
    "pbvs": (0.000216, 0.000377, 1.02, 1.16), "pbvs, faults": (0.0958, 0.153, 0.94, 1.08),
    "ibvs2half": (0.000215, 0.000375, 1.02, 1.16),
    "ibvs2half, faults": (0.181, 0.385, 0.96, 1.12),
    "partitioned": (0.00022, 0.000381, 1.02, 1.16),
    "partitioned, faults": (0.113, 0.188, 0.96, 1.08),
    "ibvs": (0.000212, 0.000368, 1.02, 1.16), "ibvs, faults": (0.0913, 0.143, 0.94, 1.08),
}


def test_the_stored_runs_plot_the_table_of_docs_laws():
    tool = _tool()
    runs = [tool.load_run(p) for p in tool.DEFAULT_RUNS]
    assert {r.horizon for r in runs} == {"at the 3 s horizon"}
    errors, settle = tool.curves(runs), tool.curves(runs, settle=True)
    assert list(errors) == list(settle) == list(LAWS_TABLE)
    for label, (p50, p95, t50, t95) in LAWS_TABLE.items():
        e, t = np.asarray(errors[label]), np.asarray(settle[label])
        assert len(e) == len(t) == 200 and np.all(np.isfinite(e)) and e.max() < 1.0, label
        assert np.all(np.isfinite(t)) and t.max() < 3.0, label  # every trial settled
        for x, q, want in ((e, 0.5, p50), (e, 0.95, p95), (t, 0.5, t50), (t, 0.95, t95)):
            got = np.quantile(x, q, method="inverted_cdf")
            assert math.isclose(got, want, rel_tol=5e-3), (label, q, got, want)
