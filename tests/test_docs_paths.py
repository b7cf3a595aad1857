"""Every file path, module and command that README.md and docs/*.md name exists.

Checked: markdown link targets; backticked paths (`a/b.py`, `dir/`, globs, `file.py::Name`);
backticked dotted names under a project package (`vision.marks.measure_marks`,
`controllers.ann.law.AnnLaw.from_checkpoint`: the module file and each name defined in it);
the commands of `run.py ...`, `python -m ...` and `make ...` lines; the flags given to a
`run.py` command (against that command's own argparse parser) and to a script of the tree
(`benchmarks/x.py --repeats 3`: the flags its `add_argument` calls declare); the Makefile
variables set on a `make` line; and the scenario and training-config keys (`--set K=V`,
`--sweep K=...`, `key: value` / `key=value` spans and bare dotted keys such as
`controller.ibvs.secondary_gain`) against the dataclasses `yaml_load_typed` reads. Output
folders (`out/...`) and placeholders (`<...>`, `KEY`, `COMMAND`) are not of the tree and are
skipped, and so is a span quoting an `error:` (it shows a refused input on purpose).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import re
import typing
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PACKAGES = ("common", "vision", "models", "controllers", "diagrams", "simulation",
            "experiments", "benchmarks", "tools", "tests")
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"```[a-z]*\n(.*?)```", re.S)
PATH_SUFFIXES = (".py", ".yaml", ".md", ".pt", ".json", ".png", ".svg", ".npz", ".urdf",
                 ".toml", ".txt", ".html", ".jsonl", ".csv", ".dot")


@cache
def _text(doc: Path) -> str:
    return doc.read_text()


def _spans(doc: Path) -> list[str]:
    """Backticked spans outside the fenced blocks."""
    return CODE.findall(FENCE.sub("", _text(doc)))


OUTPUTS = ("out", "mutants")  # folders runs write (not in the tree)


def _is_path(token: str) -> bool:
    if any(c in token for c in " <>=$|") or token.startswith(("http", "-")):
        return False
    first = token.split("/")[0]
    if first in OUTPUTS or first.isupper():  # outputs, and placeholders such as OUT/ or DIR/
        return False
    head = token.split("::")[0]
    if "/" not in head:
        return False
    return head.endswith(PATH_SUFFIXES) or head.endswith("/") or "*" in head or \
        (ROOT / head).exists() or head.split("/")[0] in PACKAGES + ("scenarios", "docs")


def _names_in(path: Path) -> dict[str, set[str]]:
    """Top-level names of a module, each with the names defined in its body (classes)."""
    tree = ast.parse(path.read_text())
    out: dict[str, set[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            inner = {n.name for n in node.body if isinstance(n, ast.FunctionDef
                                                                | ast.AsyncFunctionDef)}
            inner |= {t.id for n in node.body if isinstance(n, ast.Assign | ast.AnnAssign)
                      for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                      if isinstance(t, ast.Name)}
            out[node.name] = inner
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if isinstance(t, ast.Name):
                    out[t.id] = set()
        elif isinstance(node, ast.ImportFrom | ast.Import):
            for a in node.names:
                out[(a.asname or a.name).split(".")[0]] = set()
    return out


def _module_file(parts: list[str]) -> tuple[Path | None, list[str]]:
    """The longest prefix of parts that is a module file or package, and the rest."""
    for k in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:k])
        for cand in (base.with_suffix(".py"), base / "__init__.py"):
            if cand.is_file():
                return cand, parts[k:]
        if k == 1 and base.is_dir():
            return base, parts[k:]
    return None, parts


def _check_names(path: Path, rest: list[str]) -> str | None:
    if not rest or path.is_dir():
        return None if not rest else f"{path} is a folder, cannot hold {'.'.join(rest)}"
    names = _names_in(path)
    if rest[0] not in names:
        return f"{path.relative_to(ROOT)} defines no {rest[0]!r}"
    if len(rest) > 1 and names[rest[0]] and rest[1] not in names[rest[0]]:
        return f"{path.relative_to(ROOT)}: {rest[0]} has no {rest[1]!r}"
    return None


def missing_paths(doc: Path) -> list[str]:
    bad = []
    tokens = [t for t in LINK.findall(_text(doc)) if not t.startswith(("http", "#", "mailto"))]
    tokens = [(t.split("#")[0], doc.parent) for t in tokens]
    tokens += [(t.strip(), ROOT) for t in _spans(doc) if _is_path(t.strip())]
    for token, base in tokens:
        path_part, _, name = token.partition("::")
        path = (base / path_part).resolve()
        if re.fullmatch(r"[\w.-]+/", path_part):  # `ann/` in a row about its parent folder
            if not any(p.is_dir() for p in ROOT.glob(f"**/{path_part}")):
                bad.append(f"{token}: no such folder anywhere in the tree")
        elif "*" in path_part:
            if not list(ROOT.glob(path_part)):
                bad.append(f"{token}: no file matches")
        elif not path.exists():
            bad.append(f"{token}: no such file")
        elif name:
            err = _check_names(path, name.split("."))
            if err:
                bad.append(f"{token}: {err}")
    return bad


DOTTED = re.compile(r"^(?:" + "|".join(PACKAGES[:7]) + r")(?:\.[A-Za-z_]\w*)+$")


def missing_modules(doc: Path) -> list[str]:
    bad = []
    for span in _spans(doc):
        for token in re.split(r"[\s,()]+", span):
            token = token.rstrip(".:;")
            if not DOTTED.match(token):
                continue
            path, rest = _module_file(token.split("."))
            err = f"no module for {token}" if path is None else _check_names(path, rest)
            if err:
                bad.append(f"{token}: {err}")
    return bad


def _commands() -> set[str]:
    tree = ast.parse((ROOT / "run.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "COMMANDS":
            return {k.value for k in node.value.keys}
    raise AssertionError("run.py has no COMMANDS")


@cache
def _extras() -> set[str]:
    """The distributions pyproject.toml's optional extras install (not in the test venv)."""
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"].get(
        "optional-dependencies", {})
    return {re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower()
            for reqs in extras.values() for req in reqs}


def missing_commands(doc: Path) -> list[str]:
    text = _text(doc)
    commands = _commands()
    scenarios = {p.stem for p in (ROOT / "scenarios").glob("*.yaml")}
    targets = set(re.findall(r"^([A-Za-z_][\w-]*):", (ROOT / "Makefile").read_text(), re.M))
    bad = []
    for m in re.finditer(r"run\.py ([a-z_][\w]*)", text):
        if m.group(1) not in commands | scenarios:
            bad.append(f"run.py {m.group(1)}: neither a command nor a scenario")
    for m in re.finditer(r"python -m ([\w.]+)", text):
        name = m.group(1)
        if name.split(".")[0] in PACKAGES:
            found = _module_file(name.split("."))[0] is not None
        else:  # a tool of the environment (pytest, pip) or of an extra (mutmut: `make mutation`)
            found = (importlib.util.find_spec(name.split(".")[0]) is not None
                     or name.split(".")[0] in _extras())
        if not found:
            bad.append(f"python -m {name}: no such module")
    for m in re.finditer(r"`make ([a-z][\w-]*)|^make ([a-z][\w-]*)", text, re.M):
        name = m.group(1) or m.group(2)
        if name not in targets:
            bad.append(f"make {name}: no such target")
    variables = set(re.findall(r"^([A-Z][A-Z0-9_]*)\s*[?:]?=", (ROOT / "Makefile").read_text(),
                               re.M))
    for m in re.finditer(r"make [a-z][\w-]*((?: [A-Z][A-Z0-9_]*=\S+)+)", text):
        for var in re.findall(r"([A-Z][A-Z0-9_]*)=", m.group(1)):
            if var not in variables:
                bad.append(f"make ... {var}=: no such Makefile variable")
    return bad


def _units(doc: Path) -> list[str]:
    """The backticked spans, the lines of the fenced blocks and the command lines of indented
    code blocks (`    python run.py ...`), each without a # comment."""
    text = _text(doc)
    units = _spans(doc) + [line for block in FENCE.findall(text) for line in block.splitlines()]
    units += re.findall(r"^ {4,}((?:\.venv/bin/)?python3? .*)$", FENCE.sub("", text), re.M)
    return [u.split(" #")[0] for u in units]


@cache
def _command_flags() -> dict[str, set[str]]:
    """The option strings of run.py's scenario parser ("") and of each command's parser."""
    import run

    flags = {"": set(run.scenario_parser()._option_string_actions)}
    for name, (module, _) in run.COMMANDS.items():
        mod = importlib.import_module(module)
        if not hasattr(mod, "parser"):  # a package: its parser is in its cli module
            mod = importlib.import_module(f"{module}.cli")
        flags[name] = set(mod.parser()._option_string_actions)
    return flags


def _script_flags(path: Path) -> set[str]:
    """The flags a script declares: the string arguments of its add_argument calls."""
    flags = {"-h", "--help"}
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            flags |= {a.value for a in node.args
                      if isinstance(a, ast.Constant) and str(a.value).startswith("-")}
    return flags


FLAG = re.compile(r"(?<![\w-])(--[a-z][\w-]*)")


def unknown_flags(doc: Path) -> list[str]:
    """Flags on `run.py CMD ...` lines (or spans opening with a command, `compare --tasks`)
    that CMD's parser does not have, and flags a named script of the tree does not declare."""
    commands = _command_flags()
    bad = []
    for unit in _units(doc):
        if "error:" in unit:
            continue
        calls = [m.group(1) for m in re.finditer(r"(?:^|[\s/])run\.py((?:\s+[^\s|;&]+)*)", unit)]
        if unit.split(" ")[0] in commands and FLAG.search(unit):
            calls.append(" " + unit)
        for call in calls:
            words = call.split()
            command = words[0] if words and words[0] in commands else ""
            bad += [f"run.py {command or 'SCENARIO'} {flag}: no such flag ({unit.strip()!r})"
                    for flag in FLAG.findall(call) if flag not in commands[command]]
        for m in re.finditer(r"((?:benchmarks|tools|experiments)/[\w/]+\.py)((?:\s+[^\s|;&]+)*)",
                             unit):
            if (ROOT / m.group(1)).is_file():
                known = _script_flags(ROOT / m.group(1))
                bad += [f"{m.group(1)} {flag}: no such flag ({unit.strip()!r})"
                        for flag in FLAG.findall(m.group(2)) if flag not in known]
    return bad


def _dotted_keys(schema: type, prefix: str = "") -> set[str]:
    """Every key of a dataclass schema as YAML and --set name it: `controller.ibvs.gain`."""
    keys = set()
    for f in dataclasses.fields(schema):
        kind = typing.get_type_hints(schema)[f.name]
        keys.add(prefix + f.name)
        if dataclasses.is_dataclass(kind):
            keys |= _dotted_keys(kind, f"{prefix}{f.name}.")
    return keys


@cache
def _config_keys() -> tuple[set[str], set[str]]:
    """Every dotted key of a scenario (and Monte Carlo's own keys) or a training config, and
    the sections (the first parts of the dotted ones)."""
    from experiments.montecarlo.trials import INTRINSICS_KEY, SPEED_KEY
    from experiments.training.train import TrainConfig
    from simulation.scenario import Scenario

    keys = _dotted_keys(Scenario) | _dotted_keys(TrainConfig) | {INTRINSICS_KEY, SPEED_KEY}
    return keys, {k.split(".")[0] for k in keys if "." in k}


def _is_fault_name(name: str) -> bool:
    """A runtime fault (metrics.json's `faults` is keyed by them): a law's Fault flag or one
    the simulation adds (`torque_saturated`)."""
    from controllers.base import Fault

    return name.upper() in Fault.__members__ or any(
        re.search(rf"[\"']{re.escape(name)}[\"']", p.read_text())
        for p in (ROOT / "simulation").glob("*.py"))


def _is_module_name(dotted: str) -> bool:
    """`task.observe`, `calibration._dlt`: a name in a module of that stem, not a key."""
    first, second = dotted.split(".")[:2]
    return any(re.search(rf"\b{re.escape(second)}\b", p.read_text())
               for pkg in PACKAGES for p in (ROOT / pkg).glob(f"**/{first}.py"))


def unknown_keys(doc: Path) -> list[str]:
    """Keys given to --set / --sweep, and spans that are a dotted key of a scenario section
    (bare, or `key: value` / `key=value`), that no scenario or training config has."""
    keys, sections = _config_keys()
    bad = []
    for unit in _units(doc):
        if "error:" in unit:
            continue
        for m in re.finditer(r"--(?:set|sweep)\s+'?([A-Za-z_][\w.]*)\s*=", unit):
            if m.group(1) not in keys and not m.group(1).isupper():
                bad.append(f"--set {m.group(1)}=: no such scenario key ({unit.strip()!r})")
        m = re.fullmatch(r"([a-z_]+(?:\.\w+)+)(\s*(?::|=(?!=)).*)?", unit.strip())
        if not m or m.group(1).split(".")[0] not in sections or m.group(1) in keys:
            continue
        key, value = m.groups()
        if re.search(r"\.(?:" + "|".join(s.lstrip(".") for s in PATH_SUFFIXES) + r")$", key):
            continue  # a file (`target.py`), checked as a path
        if not value and (_is_module_name(key) or (key.startswith("faults.")
                                                     and _is_fault_name(key.split(".")[1]))):
            continue
        bad.append(f"{key}: no such scenario or training-config key ({unit.strip()!r})")
    return bad


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_named_paths_modules_and_commands_exist(doc):
    bad = (missing_paths(doc) + missing_modules(doc) + missing_commands(doc)
           + unknown_flags(doc) + unknown_keys(doc))
    assert not bad, f"{doc.name} names what does not exist:\n  " + "\n  ".join(bad)


def test_the_checks_find_what_is_missing(tmp_path, monkeypatch):
    """Negative control: a page naming a missing file, module, name and command fails."""
    page = tmp_path / "page.md"
    page.write_text("See [x](nope.md), `vision/nope.py`, `models/target.py::NOPE`, "
                    "`vision.marks.nope`, `controllers.nope`, `experiments/`,\n"
                    "`python run.py montecarol`, `make nope`, and `python -m vision.nope`.\n")
    _text.cache_clear()
    bad = missing_paths(page) + missing_modules(page) + missing_commands(page)
    joined = "\n".join(bad)
    for what in ("nope.md", "vision/nope.py", "NOPE", "vision.marks.nope", "controllers.nope",
                 "montecarol", "make nope", "vision.nope"):
        assert what in joined, what
    assert "experiments/" not in joined  # an existing folder passes


def test_a_tool_counts_when_installed_or_named_by_an_extra(tmp_path, monkeypatch):
    """`python -m X` of a tool outside the project: found when installed or when one of
    pyproject.toml's optional extras installs it (mutmut: `make mutation`; a clean clone's
    test venv has no mutmut), refused otherwise."""
    page = tmp_path / "page.md"
    page.write_text("`python -m mutmut run`, `python -m pytest`, `python -m nosuchtool`.\n")
    _text.cache_clear()
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "mutmut" else real(name, *a))
    bad = missing_commands(page)
    assert bad == ["python -m nosuchtool: no such module"]


def test_the_checks_find_unknown_flags_keys_and_variables(tmp_path):
    """Negative control of the flag, key and Makefile-variable checks: each planted wrong name
    is found, and the right names beside them (a command's own flag, a scenario key, Monte
    Carlo's speed key, a training-config key, a module name, a fault name, a quoted error)
    are not."""
    page = tmp_path / "page.md"
    page.write_text(
        "`run.py montecarlo --controller all --trails 5`, `run.py case_study --sett x=1`,\n"
        "`run.py versus --controller ibvs`, `compare --taks 3`, `montecarlo --trials 9`,\n"
        "`benchmarks/closed_loop.py --repeat 3`, `benchmarks/closed_loop.py --repeats 3`,\n"
        "`run.py case_study --set camera.fxx=900`, `--sweep sensing.dept=true,desired`,\n"
        "`controller.nme: ibvs`, `controller.ibvs.secondary_gian`, `controller.ibvs.gain`,\n"
        "`sensing.depth: estimated`, `--set target.speed_mps=0.01`, `networks.epochs`,\n"
        "`task.observe`, `faults.torque_saturated`, `faults.few_visible`,\n"
        "`error: --set 'camera.fy0=1': unknown key 'camera.fy0'`, `--set KEY=VALUE`,\n"
        "`make demo TORCH_SPEC=torch==2.5.1`, `make demo TORCH_SPECS=torch`.\n"
        "```bash\nrun.py calibrate --poses 8 --nois 0.5   # a comment --notaflag\n```\n\n"
        "    python run.py versus --controllers all --scenari large_rotation\n")
    _text.cache_clear()
    heads = sorted(b.split(":")[0] for b in
                   unknown_flags(page) + unknown_keys(page) + missing_commands(page))
    assert heads == sorted([
        "run.py montecarlo --trails", "run.py SCENARIO --sett", "run.py versus --controller",
        "run.py compare --taks", "benchmarks/closed_loop.py --repeat", "run.py calibrate --nois",
        "--set camera.fxx=", "--set sensing.dept=", "controller.nme",
        "controller.ibvs.secondary_gian", "make ... TORCH_SPECS=",
        "run.py versus --scenari"]), heads


def readme_listing_gaps(text: str) -> list[str]:
    """What README's lists leave out or add: the Scenarios table against scenarios/*.yaml, the
    Running-things block against run.py's commands."""
    shipped = {p.stem for p in (ROOT / "scenarios").glob("*.yaml")}
    section = re.search(r"^## Scenarios\n(.*?)^## ", text, re.S | re.M)
    rows = re.findall(r"^\| ([^|]+) \|", section.group(1), re.M) if section else []
    tabled = {name for row in rows for name in re.findall(r"`([\w.-]+)`", row)}
    bad = [f"scenario {n}: shipped, not in the Scenarios table" for n in sorted(shipped - tabled)]
    bad += [f"scenario {n}: in the Scenarios table, not shipped" for n in sorted(tabled - shipped)]
    block = re.search(r"^## Running things\n+```bash\n(.*?)```", text, re.S | re.M)
    shown = set(re.findall(r"run\.py (\w+)", block.group(1))) if block else set()
    bad += [f"run.py {c}: not shown under Running things" for c in sorted(_commands() - shown)]
    return bad


def test_readme_lists_every_scenario_and_command():
    assert readme_listing_gaps(_text(ROOT / "README.md")) == []


def test_the_listing_check_finds_a_missing_and_an_extra_name():
    """Negative control: README's text with one scenario row renamed and one command line
    dropped."""
    text = _text(ROOT / "README.md").replace("| `wrist_singularity` |", "| `wrist_singular` |", 1)
    text = re.sub(r"^\.venv/bin/python run\.py calibrate .*\n", "", text, flags=re.M)
    assert sorted(readme_listing_gaps(text)) == [
        "run.py calibrate: not shown under Running things",
        "scenario wrist_singular: in the Scenarios table, not shipped",
        "scenario wrist_singularity: shipped, not in the Scenarios table"]


def orphan_figures(docs: list[Path], folder: Path) -> list[str]:
    """Files of `folder` no page links to or names in a backticked span (a figure no page
    shows or explains is a stale one)."""
    linked = {(doc.parent / t.split("#")[0]).resolve() for doc in docs
              for t in LINK.findall(doc.read_text()) if not t.startswith(("http", "#"))}
    named = {Path(t.strip()).name for doc in docs for t in CODE.findall(doc.read_text())}
    return sorted(p.name for p in folder.iterdir()
                  if p.resolve() not in linked and p.name not in named)


def test_every_figure_in_docs_figures_is_shown_or_named_by_a_page():
    assert orphan_figures(DOCS, ROOT / "docs" / "figures") == []


def test_the_orphan_check_finds_an_unlinked_figure(tmp_path):
    """Negative control: a page linking one figure and naming another; the third, which it
    only mentions unquoted, is reported."""
    (tmp_path / "figures").mkdir()
    for name in ("shown.png", "named.png", "stale.png"):
        (tmp_path / "figures" / name).write_bytes(b"")
    page = tmp_path / "page.md"
    page.write_text("![a](figures/shown.png), [b](figures/shown.png#x), `named.png`, stale.png\n")
    assert orphan_figures([page], tmp_path / "figures") == ["stale.png"]
