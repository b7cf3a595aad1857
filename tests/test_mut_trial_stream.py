"""trials.jsonl read back, de-duplicated and checked for resuming, and trials.csv, on files
written by hand (experiments.montecarlo.stream).

README: a torn last line (a write cut by a kill) is dropped and cut from the file; anything
else damaged is refused naming the file and the line; a repeated trial counts once; --resume
refuses another configuration naming what differs. Written against surviving mutants of
experiments/ (docs/mutation.md).
"""

from __future__ import annotations

import json

import pytest

from experiments.montecarlo.stream import (
    ResumeError,
    TrialStream,
    check_fingerprint,
    drop_duplicates,
    read_stream,
    rows_to_csv,
    write_fingerprint,
)


def row(trial, **kw):
    return {"config": "baseline", "controller": "ibvs", "trial": trial, "status": "converged",
            **kw}


def line(r) -> str:
    return json.dumps(r) + "\n"


def test_a_torn_last_line_is_dropped_and_cut_from_the_file(tmp_path):
    p = tmp_path / "trials.jsonl"
    good = line(row(0)) + line(row(1))
    p.write_text(good + '{"config": "baseline", "contr')
    assert [r["trial"] for r in read_stream(p)] == [0, 1]
    assert p.read_text() == good
    # a complete last object without its newline was cut too (the newline is written last)
    p.write_text(good + json.dumps(row(2)))
    assert [r["trial"] for r in read_stream(p)] == [0, 1]
    assert p.read_text() == good
    # an intact file is left as it is, blank lines skipped
    p.write_text(line(row(0)) + "\n" + line(row(1)))
    assert [r["trial"] for r in read_stream(p)] == [0, 1]
    assert p.read_text() == line(row(0)) + "\n" + line(row(1))
    # ... so that a resumed run appends on a line of its own (a blank line once made the
    # rewrite cut the last row's newline, and the next row joined it: a damaged file)
    p.write_text(line(row(0)) + "\n" + line(row(1)) + '{"torn')
    assert [r["trial"] for r in read_stream(p)] == [0, 1]
    s = TrialStream(p, fresh=False)
    s.append(row(2))
    s.close()
    assert [r["trial"] for r in read_stream(p)] == [0, 1, 2]
    assert read_stream(tmp_path / "none.jsonl") == []


@pytest.mark.parametrize("bad,what", [
    ('{"config": "baseline", "contr\n', r":2: not a JSON line"),
    ("[1, 2]\n", r":2: not a trial row \(a JSON list, not an object\)"),
    ('{"config": "a", "trial": 1}\n', r":2: not a trial row \(no 'controller', 'status'\)"),
    (line(row(True)), r":2: trial True is not a trial index"),
    (line(row(1.0)), r":2: trial 1.0 is not a trial index"),
    (line(row("1")), r":2: trial '1' is not a trial index"),
])
def test_a_damaged_line_before_the_last_is_refused_with_its_number(tmp_path, bad, what):
    p = tmp_path / "trials.jsonl"
    text = line(row(0)) + bad + line(row(5))
    p.write_text(text)
    with pytest.raises(ResumeError, match=what) as e:
        read_stream(p)
    assert str(e.value).startswith(f"{p}:2: ")
    assert p.read_text() == text  # left as it was


def test_a_repeated_trial_counts_once_and_the_file_is_rewritten(tmp_path):
    p = tmp_path / "trials.jsonl"
    rows = [row(0, x=1), row(1), row(0, x=2), row(1), row(2)]
    p.write_text("".join(line(r) for r in rows))
    key = lambda r: (r["config"], r["controller"], r["trial"])  # noqa: E731
    kept, repeated = drop_duplicates(p, rows, key)
    assert [(r["trial"], r.get("x")) for r in kept] == [(0, 1), (1, None), (2, None)]
    assert repeated == [("baseline", "ibvs", 0), ("baseline", "ibvs", 1)]
    assert [json.loads(x)["trial"] for x in p.read_text().splitlines()] == [0, 1, 2]
    p.write_text("untouched")
    kept, repeated = drop_duplicates(p, kept, key)
    assert repeated == [] and p.read_text() == "untouched"


def test_the_stream_appends_flushed_lines_and_returns_the_row_as_it_reads_back(tmp_path):
    p = tmp_path / "sub" / "trials.jsonl"
    s = TrialStream(p, fresh=True)
    back = s.append(row(0, v=(1, 2), e=float("nan")))
    assert back["v"] == [1, 2] and back["e"] != back["e"]  # a tuple reads back as a list
    assert p.read_text().count("\n") == 1  # flushed before close
    s.close()
    s = TrialStream(p, fresh=False)
    s.append(row(1))
    s.close()
    assert [r["trial"] for r in read_stream(p)] == [0, 1]
    TrialStream(p, fresh=True).close()
    assert p.read_text() == ""


def test_resume_refuses_another_configuration_naming_what_differs(tmp_path):
    with pytest.raises(ResumeError, match="holds no Monte Carlo run"):
        check_fingerprint(tmp_path, {"seed": 0})
    fp = {"seed": 0, "trials": 20, "overrides": ["x=" + "a" * 100], "same": [1, 2]}
    write_fingerprint(tmp_path, fp)
    check_fingerprint(tmp_path, dict(fp))  # the same: accepted
    check_fingerprint(tmp_path, {**fp, "same": (1, 2)})  # as it reads back from JSON
    with pytest.raises(ResumeError) as e:
        check_fingerprint(tmp_path, {**fp, "seed": 1, "overrides": ["y"]})
    msg = str(e.value)
    long = json.dumps(fp["overrides"])
    assert ("(overrides: " + long[:77] + "... there, [\"y\"] now; seed: 0 there, 1 now)") in msg
    assert "trials" not in msg and msg.startswith(f"--resume: {tmp_path} was made with")
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(ResumeError, match="cannot be read"):
        check_fingerprint(tmp_path, fp)
    (tmp_path / "run.json").write_text("[]")
    with pytest.raises(ResumeError, match="cannot be read"):
        check_fingerprint(tmp_path, fp)


def test_the_csv_flattens_lists_and_fault_times():
    text = rows_to_csv([row(3, faults={"damping": 0.1234, "singular": 2.0},
                            desired_q=[0.123456789, 1, -2.5], sweep_value=[0.1, 0.0],
                            final_error_px=0.5, unknown_key=1, message="a, b")])
    head, body = text.splitlines()
    assert head.startswith("config,sweep_key,sweep_value,controller,trial,status,converged,")
    assert head.endswith(",target_velocity_mps,message") and "unknown_key" not in head
    cells = dict(zip(head.split(","), next(iter(
        __import__("csv").reader([body]))), strict=True))
    assert cells["faults"] == "damping@0.123;singular@2.000"
    assert cells["desired_q"] == "0.12346 1 -2.5"
    assert cells["sweep_value"] == "0.1 0"
    assert cells["trial"] == "3" and cells["final_error_px"] == "0.5"
    assert cells["message"] == "a, b" and cells["iterations"] == ""
