"""Every command line of run.py, table-driven, through each command's real parser.

The options are found by introspecting each parser (so a new flag fails here until it has a
row), but what each option must be is written below by hand, as a known-answer table: its
dest, default, action, choices, metavar and nargs; a value given and what it parses to; a bad
value and the words of its refusal; and what its `--help` line says the default is. Checked
for each option: absent it parses to its default, given it parses to its typed value (under
every alias), `--help` lists it with a non-empty help text that states the default, a bad or
out-of-range value is exit 2 with `PROG: error: argument --flag: ...` naming the command,
the flag and the limit. Written against whole classes of surviving mutants of experiments/
(argparse's `help=None`, `metavar=None`, `type=None`, `default=None`, `prog=None`,
`p.error(None)`, removed keywords; docs/mutation.md).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

import run
from common.paths import PROJECT_ROOT
from experiments import calibrate, compare, versus
from experiments.montecarlo import cli as mc_cli
from experiments.training import cli as train_cli

CKPT = str(PROJECT_ROOT / "controllers" / "ann" / "default.pt")
TRAIN_YAML = str(PROJECT_ROOT / "scenarios" / "training" / "default.yaml")
ALL_LAWS = ("ibvs", "rives", "ann", "pbvs", "ibvs2half", "partitioned")
TEACHERS = ("rives", "ibvs", "pbvs", "ibvs2half", "partitioned")
NOT_OURS = "192.0.2.1"  # TEST-NET-1 (RFC 5737): never an address of this machine

# what argparse makes of `action=`
STORE, TRUE, APPEND = "store", "store_true", "append"
ACTION_CLASS = {STORE: argparse._StoreAction, TRUE: argparse._StoreTrueAction,
                APPEND: argparse._AppendAction}


class Opt:
    """One option's known answers. `given` is the argv after the flag ({tmp} = a fresh
    folder), `value` what it parses to; `bad` the argv after the flag that must be refused
    and `says` words of the refusal; `shows` what the --help line states as the default."""

    def __init__(self, flags, dest, default, action=STORE, *, given=(), value=True,
                 choices=None, metavar=None, nargs=None, bad=None, says="", shows=None):
        self.flags, self.dest, self.default, self.action = tuple(flags), dest, default, action
        self.given, self.value, self.choices = list(given), value, choices
        self.metavar, self.bad, self.says, self.shows = metavar, bad, says, shows
        self.nargs = 0 if action == TRUE else nargs  # a switch takes no value


def _out(dest="out", default=None, shows=None):
    return Opt(["--out"], dest, default, given=["{tmp}/o"], value="{tmp}/o",
               bad=["{tmp}/file"], says="exists and is not a folder",
               shows=shows if shows is not None else f"default: {default}")


def _set():
    return Opt(["--set"], "overrides", [], APPEND, given=["a=1", "--set", "b=2"],
               value=["a=1", "b=2"], metavar="KEY=VALUE", shows="repeatable")


QUIET_ALIASED = Opt(["--quiet", "--no-progress"], "quiet", False, TRUE, bad=["=1"],
                    says="ignored explicit argument", shows="no progress bars")
NO_MESHCAT_IDLE = Opt(["--no-meshcat"], "no_meshcat", False, TRUE,
                      shows="this command does not start Meshcat")


def _batch(workers, shows):
    return [
        Opt(["--workers"], "workers", workers, given=["3"], value=3, bad=["1025"],
            says="must be in [1, 1024], got 1025", shows=shows),
        Opt(["--backend"], "backend", "local", given=["ray"], value="ray",
            choices=("local", "ray"), bad=["dask"], says="invalid choice: 'dask'",
            shows="local process pool (default)"),
        Opt(["--address"], "address", None, given=["10.0.0.1:6379", "--backend", "ray"],
            value="10.0.0.1:6379", shows="default: $RAY_ADDRESS"),
    ]


HERE = f"default {max(1, os.cpu_count() or 1)} here"

COMMANDS = {
    "run.py": dict(
        parse=lambda argv: run.scenario_parser().parse_args(argv),
        parser=run.scenario_parser, describes="Simulate a visual-servo scenario",
        usage="usage: run.py [-h]", opts=[
            Opt([], "scenario", None, given=["rives"], value="rives", nargs="?",
                shows="scenario name or YAML path"),
            Opt(["--list"], "list", False, TRUE, shows="list the scenarios"),
            Opt(["--no-meshcat"], "no_meshcat", False, TRUE, shows="do not start Meshcat"),
            Opt(["--meshcat-host"], "meshcat_host", "localhost", given=["127.0.0.1"],
                value="127.0.0.1", metavar="HOST", bad=[NOT_OURS],
                says="is not an address of this machine", shows="default: localhost"),
            Opt(["--serve"], "serve", False, TRUE, shows="keep the live Meshcat page open"),
            _out(shows="default: the scenario's"),
            _set(),
        ]),
    "run.py montecarlo": dict(
        parse=mc_cli.parse_args, parser=mc_cli.parser,
        describes="Monte Carlo evaluation: N seeded random servo tasks per controller",
        usage="[--trials N] [--seed S] [--scenario NAME]", opts=[
            Opt(["--controller"], "controller", "ibvs", given=["all"], value="all",
                choices=(*ALL_LAWS, "all"), bad=["ibvss"], says="invalid choice: 'ibvss'",
                shows="default: ibvs"),
            Opt(["--trials"], "trials", 50, given=["7"], value=7, bad=["100001"],
                says="must be in [1, 100000], got 100001", shows="default: 50"),
            Opt(["--seed"], "seed", 0, given=["4294967295"], value=4294967295, bad=["x"],
                says="expected an integer, got 'x'", shows="default: 0"),
            Opt(["--scenario"], "scenario", "case_study", given=["rives"], value="rives",
                shows="default: case_study"),
            _set(),
            Opt(["--sweep"], "sweep", [], APPEND, given=["a=1,2", "--sweep", "b=3"],
                value=["a=1,2", "b=3"], metavar="KEY=v1,v2,...", shows="repeatable"),
            Opt(["--duration"], "duration", None, given=["2.5"], value=2.5, bad=["0"],
                says="must be a finite number in (0, ", shows="default: the scenario's"),
            Opt(["--stop-after"], "stop_after", 0.2, given=["0"], value=0.0, bad=["-0.1"],
                says="must be a finite number in [0, ", shows="default: 0.2"),
            Opt(["--kinematic"], "kinematic", False, TRUE, shows="dynamics-free fast path"),
            *_batch(None, HERE),
            _out(default="out/montecarlo"),
            QUIET_ALIASED, NO_MESHCAT_IDLE,
            Opt(["--resume"], "resume", False, TRUE, shows="redo only its missing trials"),
        ]),
    "run.py calibrate": dict(
        parse=calibrate.parse_args, parser=calibrate.parser,
        describes="Calibration in the loop (chapter Section 2.1, Eq. 17-23)",
        usage="usage: run.py calibrate [-h]",
        opts=[
            Opt(["--scenario"], "scenario", "case_study", given=["rives"], value="rives",
                shows="default: case_study"),
            Opt(["--poses"], "poses", None, given=["100"], value=100, bad=["0"],
                says="must be in [1, 100], got 0", shows="default: the scenario's"),
            Opt(["--noise"], "noise", None, given=["0.5"], value=0.5, bad=["-1"],
                says="must be a finite number in [0, 100]", shows="default: the scenario's"),
            Opt(["--method"], "method", None, given=["dlt"], value="dlt",
                choices=("lsq", "dlt"), bad=["svd"], says="invalid choice: 'svd'",
                shows="default: the scenario's"),
            Opt(["--seed"], "seed", None, given=["0"], value=0, bad=["4294967296"],
                says="must be in [0, 2^32), got 4294967296",
                shows="default: the scenario's seed"),
            Opt(["--trials"], "trials", 10, given=["10000"], value=10000, bad=["0"],
                says="must be in [1, 10000], got 0", shows="default: 10"),
            _set(),
            _out(default="out/calibrate"),
            QUIET_ALIASED, NO_MESHCAT_IDLE,
        ]),
    "run.py compare": dict(
        parse=lambda argv: compare.parser().parse_args(argv), parser=compare.parser,
        describes="the neural servo against its teacher (the chapter's Figs. 10-14)",
        usage="usage: run.py compare [-h]", opts=[
            Opt(["--checkpoint"], "checkpoint", CKPT, given=["x.pt"], value="x.pt",
                shows=f"default: {CKPT}"),
            Opt(["--tasks"], "tasks", 50, given=["3"], value=3, bad=["0"],
                says="must be in [1, 100000], got 0", shows="default: 50"),
            Opt(["--streams"], "streams", 3, given=["1"], value=1, bad=["0"],
                says="must be in [1, ", shows="default: 3"),
            Opt(["--family"], "family", "training", given=["rotation"], value="rotation",
                choices=("training", "rotation"), bad=["spin"], says="invalid choice: 'spin'",
                shows="default: training"),
            Opt(["--sweep-tasks"], "sweep_tasks", 20, given=["2"], value=2, bad=["100001"],
                says="must be in [1, 100000], got 100001", shows="default: 20"),
            Opt(["--scales"], "scales", [0.5, 1.0, 1.5, 2.0, 3.0], given=["1", "10"],
                value=[1.0, 10.0], nargs="+", bad=["0"], says="must be a finite number in (0, 10]",
                shows="default: [0.5, 1.0, 1.5, 2.0, 3.0]"),
            Opt(["--steps"], "steps", 250, given=["100000"], value=100000, bad=["0"],
                says="must be in [1, 100000], got 0", shows="default: 250"),
            *_batch(2, "default 2;"),
            Opt(["--seed"], "seed", 12345, given=["7"], value=7, bad=["x"],
                says="expected an integer, got 'x'", shows="default: 12345"),
            _out(default="out/compare"),
            Opt(["--no-drake"], "no_drake", False, TRUE, shows="skip the Drake-loop"),
            Opt(["--newton-steps"], "newton_steps", 1, given=["0"], value=0, metavar="0..3",
                choices=range(4), bad=["4"], says="invalid choice: 4",
                shows="default: controller.ann.newton_steps's"),
            Opt(["--no-baselines"], "no_baselines", False, TRUE, shows="mean-gain baseline"),
            Opt(["--ranges"], "ranges", "fixed", given=["checkpoint"], value="checkpoint",
                choices=("fixed", "checkpoint"), bad=["wide"], says="invalid choice: 'wide'",
                shows="default: fixed"),
            QUIET_ALIASED,
        ]),
    "run.py versus": dict(
        parse=lambda argv: versus.parser().parse_args(argv), parser=versus.parser,
        describes="Controllers head to head from the same start in the Drake loop",
        usage="usage: run.py versus [-h]", opts=[
            Opt(["--controllers"], "controllers", "ibvs,rives", given=["all"], value="all",
                shows="default ibvs,rives"),
            Opt(["--scenario"], "scenario", "case_study", given=["rives"], value="rives",
                shows="default: case_study"),
            Opt(["--duration"], "duration", None, given=["1"], value=1.0, bad=["inf"],
                says="must be a finite number in (0, ", shows="default: the scenario's"),
            _out(shows="default: see above"),
            QUIET_ALIASED, _set(), NO_MESHCAT_IDLE,
        ]),
    "run.py train": dict(
        parse=lambda argv: train_cli.parser().parse_args(argv), parser=train_cli.parser,
        describes="the teacher's rollouts and the gain networks",
        usage="usage: run.py train [-h]", opts=[
            Opt(["--config"], "config", TRAIN_YAML,
                given=[str(PROJECT_ROOT / "scenarios/training/partitioned.yaml")],
                value=str(PROJECT_ROOT / "scenarios/training/partitioned.yaml"),
                bad=["{tmp}/none.yaml"], says="is not a file",
                shows="default: scenarios/training/default.yaml"),
            Opt(["--teacher"], "teacher", None, given=["partitioned"], value="partitioned",
                choices=TEACHERS, bad=["ann"], says="invalid choice: 'ann'",
                shows="default: the config's teacher"),
            Opt(["--patterns"], "patterns", None, given=["100000"], value=100000,
                bad=["100001"], says="must be in [1, 100000], got 100001",
                shows="default: the config's patterns"),
            Opt(["--epochs"], "epochs", None, given=["1"], value=1, bad=["0"],
                says="must be in [1, 100000], got 0", shows="default: the config's"),
            *_batch(None, "default the config's workers"),
            _out(shows="default: the config's out_dir"),
            Opt(["--seed"], "seed", None, given=["4294967295"], value=4294967295,
                bad=["4294967296"], says="must be in [0, 2^32), got 4294967296",
                shows="default: the config's seed"),
            Opt(["--install"], "install", None, given=[], value=CKPT, nargs="?",
                metavar="PATH", bad=["{tmp}"], says="is a folder, expected a file path",
                shows="default controllers/ann/default.pt"),
            QUIET_ALIASED,
        ]),
}

ROWS = [(cmd, o) for cmd, spec in COMMANDS.items() for o in spec["opts"]]
IDS = [f"{cmd.replace('run.py ', '')}:{(o.flags or (o.dest,))[0]}" for cmd, o in ROWS]


def _fill(tokens, tmp: Path):
    if isinstance(tokens, str):
        return tokens.replace("{tmp}", str(tmp))
    if isinstance(tokens, list):
        return [_fill(t, tmp) for t in tokens]
    return tokens


@pytest.fixture(autouse=True)
def _private_cwd(tmp_path, monkeypatch):
    """A default --out (out/montecarlo, ...) is probed by creating it and removing it again:
    in a folder of this test's own, not in one that a parallel test probes at once."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def tmp(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    return tmp_path


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_every_option_of_every_parser_has_a_row(cmd):
    p = COMMANDS[cmd]["parser"]()
    found = {tuple(a.option_strings) or (a.dest,) for a in p._actions
             if not isinstance(a, argparse._HelpAction)}
    table = {o.flags or (o.dest,) for o in COMMANDS[cmd]["opts"]}
    assert found == table, f"{cmd}: options without a row {found - table}, rows without an " \
                           f"option {table - found}"


@pytest.mark.parametrize("cmd,o", ROWS, ids=IDS)
def test_each_option_is_what_its_row_says(cmd, o):
    p = COMMANDS[cmd]["parser"]()
    (a,) = [a for a in p._actions if (tuple(a.option_strings) or (a.dest,)) == (o.flags or
                                                                             (o.dest,))]
    assert a.dest == o.dest
    assert type(a) is ACTION_CLASS[o.action]
    assert a.metavar == o.metavar
    assert a.nargs == o.nargs
    assert (a.choices is None) == (o.choices is None)
    if o.choices is not None:
        assert list(a.choices) == list(o.choices)


@pytest.mark.parametrize("cmd,o", ROWS, ids=IDS)
def test_each_option_parses_its_default_when_absent(cmd, o):
    args = COMMANDS[cmd]["parse"]([])
    got = getattr(args, o.dest)
    assert got == o.default and type(got) is type(o.default), (got, o.default)


@pytest.mark.parametrize("cmd,o", ROWS, ids=IDS)
def test_each_option_parses_its_typed_value_when_given(cmd, o, tmp):
    for flag in o.flags or ("",):
        argv = _fill(([flag] if flag else []) + o.given, tmp)
        got = getattr(COMMANDS[cmd]["parse"](argv), o.dest)
        want = _fill(o.value, tmp)
        assert got == want and type(got) is type(want), (argv, got, want)
        if isinstance(want, list):
            assert [type(x) for x in got] == [type(x) for x in want]


@pytest.mark.parametrize("cmd,o", ROWS, ids=IDS)
def test_help_lists_each_option_with_its_default(cmd, o, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "10000")  # one line per option: no wrapping to undo
    with pytest.raises(SystemExit) as e:
        COMMANDS[cmd]["parse"](["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    lead = "  " + (", ".join(o.flags) if o.flags else o.dest)
    lines = text.splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith(lead)
              and (len(ln) == len(lead) or ln[len(lead)] in " =")]
    assert len(starts) == 1, (lead, text)
    first, *rest = lines[starts[0]:]
    # the option's block: its invocation, then its help on that line (after two spaces) or
    # on the lines below, indented further than the next option's
    block = [first.strip().split("  ", 1)[1] if "  " in first.strip() else ""]
    for ln in rest:
        if not ln.startswith("   "):
            break
        block.append(ln.strip())
    help_text = " ".join(x for x in block if x)
    assert help_text, f"{lead}: no help text"
    assert o.shows in help_text, (o.shows, help_text)


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_help_names_the_command_and_what_it_does(cmd, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "10000")
    with pytest.raises(SystemExit):
        COMMANDS[cmd]["parse"](["--help"])
    text = capsys.readouterr().out
    assert COMMANDS[cmd]["usage"] in text.splitlines()[0] + " ".join(text.split())
    assert COMMANDS[cmd]["describes"] in " ".join(text.split())


BAD_ROWS = [(cmd, o) for cmd, o in ROWS if o.bad is not None]


@pytest.mark.parametrize("cmd,o", BAD_ROWS,
                         ids=[i for i, (_, o) in zip(IDS, ROWS, strict=True) if o.bad])
def test_a_bad_value_is_exit_2_naming_the_command_and_the_flag(cmd, o, tmp, capsys):
    flag = o.flags[0]
    bad = _fill(o.bad, tmp)
    argv = [flag + bad[0]] if bad[0].startswith("=") else [flag, *bad]
    with pytest.raises(SystemExit) as e:
        COMMANDS[cmd]["parse"](argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"{cmd}: error: argument {'/'.join(o.flags)}: " in err, err
    assert o.says in err, err


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_an_unknown_flag_is_exit_2_naming_the_command_and_the_flag(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        COMMANDS[cmd]["parse"](["--no-such-flag"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"{cmd}: error: unrecognized arguments: --no-such-flag" in err, err


@pytest.mark.parametrize("argv,says", [
    (["--seed", "4294967296"], "argument --seed: must be in [0, 2^32), got 4294967296"),
    (["--seed", "-1"], "argument --seed: must be in [0, 2^32), got -1"),
    (["--address", "10.0.0.1:6379"], "--address '10.0.0.1:6379' joins a Ray cluster: it "
                                     "needs --backend ray"),
])
def test_montecarlo_refuses_a_seed_out_of_range_and_an_address_without_ray(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        mc_cli.parse_args(argv)
    assert e.value.code == 2
    assert f"run.py montecarlo: error: {says}" in capsys.readouterr().err


@pytest.mark.parametrize("cpus,shown", [(1, "default 1 here"), (None, "default 1 here"),
                                        (8, "default 8 here")])
def test_the_workers_help_states_this_machines_cpus(cpus, shown, monkeypatch, capsys):
    monkeypatch.setattr(os, "cpu_count", lambda: cpus)
    monkeypatch.setenv("COLUMNS", "10000")
    with pytest.raises(SystemExit):
        mc_cli.parse_args(["--help"])
    (line,) = [ln for ln in capsys.readouterr().out.splitlines() if "--workers" in ln
               and "worker processes" in ln]
    assert f"({shown}; ray: the cluster's CPUs; at most 1024" in line


@pytest.mark.parametrize("cmd,argv,says", [
    ("run.py train", ["--config", "{dup}"], "duplicate key"),
    ("run.py train", ["--config", "{tmp}"], "is not a file"),
    ("run.py train", ["--install", "{tmp}/file/x.pt"], "cannot write"),
    ("run.py montecarlo", ["--out", " "], "expected a folder, got an empty path"),
    ("run.py montecarlo", ["--out", "{tmp}/file/sub"], "/file is not a directory)"),
    ("run.py montecarlo", ["--trials", "many"], "expected an integer, got 'many'"),
    ("run.py montecarlo", ["--stop-after", "soon"], "expected a number, got 'soon'"),
    ("run.py montecarlo", ["--duration", "nan"], "must be a finite number in (0, "),
    ("run.py", ["--meshcat-host", "nohost.invalid"], "is not localhost, this machine's name"),
])
def test_each_validators_refusal_names_the_flag_and_why(cmd, argv, says, tmp, capsys):
    (tmp / "dup.yaml").write_text("teacher: ibvs\nteacher: rives\n")
    argv = [a.replace("{dup}", str(tmp / "dup.yaml")).replace("{tmp}", str(tmp))
            for a in argv]
    with pytest.raises(SystemExit) as e:
        COMMANDS[cmd]["parse"](argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"{cmd}: error: argument {argv[0]}" in err and says in err, err


def test_a_number_flag_is_finite_even_under_an_infinite_bound():
    """float_in's contract is a finite number: inf and nan are refused whatever the bounds."""
    import math

    from experiments.cli import float_in

    parse = float_in(0.0, math.inf)
    assert parse("1e300") == 1e300
    for text in ("inf", "nan", "-inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be a finite number"):
            parse(text)
