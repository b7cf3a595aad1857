"""Mutation testing of the compiled kernels (common/jit.py's `@njit` functions).

    python tools/mutation.py kernels --seed 9 --sample 60 --jobs 1
    python tools/mutation.py kernels --only models.kinematics controllers.joint_mapping

mutmut 3 does not mutate a decorated function (its trampoline would replace what the
decorator wraps), so the `@njit` kernels have no mutants in the other packages' runs; and a
trampoline, a Python function, could not be called from compiled code anyway. This driver
uses mutmut's own mutation operators (the same types, the string ones off, as
tools/mutation.py) on the kernels only, and runs each mutant as numba compiles it:

1. the project is copied to out/mutation/kernels/ (tools/mutation.py's `prepare`);
2. the mutants: each kernel module's source with its `@njit` lines removed is handed to
   mutmut's `create_mutations`; every mutation inside a kernel is one mutant, named as mutmut
   names it (`vision.normalization.x_normalize_pair_kernel__mutmut_3`), whose source is the
   module with that one function mutated and its decorator put back;
3. the test map: the package's tests run once on the unmutated copy, each test noting the
   kernels it calls from Python (through the dispatcher's `__call__`), closed over the
   kernels each kernel calls in compiled code (by name, from the source); the tests that
   fail there are left out;
4. each mutant: its module written into the copy, then `pytest -x` of the tests that reach
   the mutated kernel (fastest first) with a fresh NUMBA_CACHE_DIR, so that every kernel is
   compiled from the source on disk. A cache shared between mutants would be stale: numba
   keys a cached kernel on its own file's time stamp only, so a caller in another file
   keeps the compiled code of an old callee (epipolar_frame_kernel kept
   normalize_pair_kernel's original body after normalization.py changed; docs/mutation.md).
   A failing test or a mutant numba refuses to compile is "killed" (the second also noted
   as "compile"), a run past its time limit "timeout", otherwise "survived";
   "no tests" if no test reaches the kernel. The module is put back after each mutant.

Results stream to out/mutation/kernels_seed<S>.jsonl (one line a mutant; `--resume` skips
those done), then kernels_seed<S>.json (counts, per-module rates, Wilson interval) and
kernels_seed<S>_survivors.txt (the diffs). Not NUMBA_DISABLE_JIT: that runs the kernels as
Python, whose integers, overflow, typing and bounds differ from the compiled code's, so a
mutant's fate there says nothing certain about the kernel that runs.
"""

from __future__ import annotations

import ast
import difflib
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KERNEL_DIRS = ("common", "vision", "models", "controllers")
DECORATOR = re.compile(r"^@njit[ \t]*\n", re.MULTILINE)

# The test map's pytest plugin (written into the copy as a file and loaded with -p).
MAP_PLUGIN = '''
import json, os, time
import pytest
from common.jit import _StopSafeDispatcher

_current = [None]
_calls = {}
_durations = {}
_failed = set()
_call = _StopSafeDispatcher.__call__


def _traced(self, *args, **kwargs):
    if _current[0] is not None:
        f = self.py_func
        _calls.setdefault(_current[0], set()).add(f"{f.__module__}.{f.__name__}")
    return _call(self, *args, **kwargs)


_StopSafeDispatcher.__call__ = _traced


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current[0] = item.nodeid
    t0 = time.monotonic()
    yield
    _durations[item.nodeid] = time.monotonic() - t0
    _current[0] = None


def pytest_runtest_logreport(report):
    if report.failed:
        _failed.add(report.nodeid)


def pytest_sessionfinish(session):
    with open(os.environ["KERNEL_MAP_OUT"], "w") as f:
        json.dump({"calls": {k: sorted(v) for k, v in _calls.items()},
                   "durations": _durations, "failed": sorted(_failed)}, f)
'''


def module_name(path: Path) -> str:
    return ".".join(path.with_suffix("").parts)


def kernel_modules(root: Path = ROOT) -> list[Path]:
    """The source files (relative to root) with a top-level `@njit` function."""
    found = []
    for d in KERNEL_DIRS:
        for p in sorted((root / d).rglob("*.py")):
            if "__pycache__" not in p.parts and DECORATOR.search(p.read_text()):
                found.append(p.relative_to(root))
    return found


def kernel_names(code: str) -> list[str]:
    """The names of the top-level functions of `code` decorated with exactly `@njit`."""
    return [n.name for n in ast.parse(code).body
            if isinstance(n, ast.FunctionDef) and len(n.decorator_list) == 1
            and isinstance(n.decorator_list[0], ast.Name) and n.decorator_list[0].id == "njit"]


def kernel_calls(root: Path, modules: list[Path]) -> dict[str, set[str]]:
    """kernel 'pkg.mod.name' -> the kernels whose names its body uses (a kernel of its own
    module first, else the one kernel of that name elsewhere)."""
    by_module = {module_name(p): kernel_names((root / p).read_text()) for p in modules}
    by_name: dict[str, list[str]] = {}
    for mod, names in by_module.items():
        for n in names:
            by_name.setdefault(n, []).append(f"{mod}.{n}")
    calls = {}
    for p in modules:
        mod = module_name(p)
        for node in ast.parse((root / p).read_text()).body:
            if not (isinstance(node, ast.FunctionDef) and node.name in by_module[mod]):
                continue
            used = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
            used |= {n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)}
            out = set()
            for u in used - {node.name}:
                if u in by_module[mod]:
                    out.add(f"{mod}.{u}")
                elif len(by_name.get(u, [])) == 1:
                    out.add(by_name[u][0])
            calls[f"{mod}.{node.name}"] = out
    return calls


def closure(direct: set[str], calls: dict[str, set[str]]) -> set[str]:
    seen, todo = set(), list(direct)
    while todo:
        k = todo.pop()
        if k not in seen:
            seen.add(k)
            todo.extend(calls.get(k, ()))
    return seen


def generate(work: Path, path: Path) -> dict[str, tuple[Callable[[], str], str]]:
    """mutant name -> (a function giving the mutated module's source, the kernel's name
    'pkg.mod.fn') for every mutation mutmut makes inside a kernel of `path` (relative to
    work, whose pyproject.toml holds the [tool.mutmut] section: the mutation types)."""
    import libcst as cst
    from mutmut import configuration
    from mutmut.mutation.file_mutation import create_mutations, deep_replace

    code = (work / path).read_text()
    kernels = set(kernel_names(code))
    stripped = DECORATOR.sub("", code)
    cwd = os.getcwd()
    os.chdir(work)
    try:
        configuration.reset_config()
        module, mutations, _, _ = create_mutations(str(path), stripped)
    finally:
        os.chdir(cwd)

    def decorated(mod):
        return mod.with_changes(body=[
            s.with_changes(decorators=[cst.Decorator(cst.Name("njit"))])
            if isinstance(s, cst.FunctionDef) and s.name.value in kernels else s
            for s in mod.body])

    if decorated(module).code != code:
        raise RuntimeError(f"{path}: the @njit lines could not be put back exactly")

    def source_of(fn, m) -> Callable[[], str]:
        return lambda: decorated(deep_replace(
            module, fn, deep_replace(fn, m.original_node, m.mutated_node))).code

    mod = module_name(path)
    out, index = {}, Counter()
    for m in mutations:
        fn = m.contained_by_top_level_function
        if not isinstance(fn, cst.FunctionDef) or fn.name.value not in kernels:
            continue
        index[fn.name.value] += 1
        name = f"{mod}.x_{fn.name.value}__mutmut_{index[fn.name.value]}"
        out[name] = (source_of(fn, m), f"{mod}.{fn.name.value}")
    return out


def env_for(cache_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_DISABLE_JIT")}
    env.update(MPLBACKEND="Agg", HYPOTHESIS_PROFILE="mutation", NUMBA_CACHE_DIR=str(cache_dir),
               PYTHONDONTWRITEBYTECODE="1")
    return env


def test_map(work: Path, tests: list[str], nice: int, log) -> dict:
    """Run `tests` once on the unmutated copy (a fresh numba cache) with the map plugin."""
    (work / "_kernel_map_plugin.py").write_text(MAP_PLUGIN)
    out = work / "kernel_map.json"
    with tempfile.TemporaryDirectory(prefix="numba-", dir=work) as cache:
        env = env_for(Path(cache))
        env["KERNEL_MAP_OUT"] = str(out)
        env["PYTHONPATH"] = str(work)
        cmd = ["nice", "-n", str(nice), sys.executable, "-m", "pytest", "-n", "0", "-q",
               "-p", "no:cacheprovider", "-p", "_kernel_map_plugin", *tests]
        subprocess.run(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
    return json.loads(out.read_text())


def run_mutant(work: Path, path: Path, source: str, tests: list[str], limit_s: float,
               nice: int) -> tuple[str, str, float]:
    """(status, detail, seconds) of one mutant: its source in place, `pytest -x` of `tests`
    with a fresh numba cache, the original source put back."""
    original = (work / path).read_text()
    (work / path).write_text(source)
    t0 = time.monotonic()
    try:
        with tempfile.TemporaryDirectory(prefix="numba-", dir=work) as cache:
            cmd = ["nice", "-n", str(nice), sys.executable, "-m", "pytest", "-n", "0", "-q",
                   "-x", "-p", "no:cacheprovider", *tests]
            try:
                p = subprocess.run(cmd, cwd=work, env=env_for(Path(cache)), text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   timeout=limit_s)
            except subprocess.TimeoutExpired:
                return "timeout", f"past {limit_s:.0f} s", time.monotonic() - t0
    finally:
        (work / path).write_text(original)
    seconds = time.monotonic() - t0
    failed = [ln for ln in p.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    detail = failed[0][:300] if failed else p.stdout.strip().splitlines()[-1][:300]
    if p.returncode == 0:
        return "survived", detail, seconds
    if "numba.core.errors" in p.stdout or "TypingError" in p.stdout:
        return "killed", "compile: " + detail, seconds
    return "killed", detail, seconds


def diff_of(original: str, source: str, path: Path) -> str:
    return "".join(difflib.unified_diff(original.splitlines(True), source.splitlines(True),
                                        f"a/{path}", f"b/{path}", n=1))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    import math
    if n == 0:
        return (float("nan"), float("nan"))
    p, d = k / n, 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


KILLED = ("killed", "timeout")


def run(spec: dict, out: Path, work: Path, prepare, size: int, seeds: list[int],
        only: list[str], nice: int, resume: bool = False) -> None:
    """The kernels' sample per seed (module names in `only`, all kernel modules when
    empty), each mutant run as above; `prepare(name, spec)` copies the project to `work`
    (tools/mutation.py's). Prints one line per sample and per module."""
    t_start = time.monotonic()
    if not (resume and (work / "kernel_map.json").exists()):
        work = prepare("kernels", spec)
    else:  # a run killed inside a mutant leaves it on disk: the kernels' sources again
        for p in kernel_modules(ROOT):
            shutil.copy2(ROOT / p, work / p)
    modules = [p for p in kernel_modules(work) if not only or module_name(p) in only]
    if not modules:
        raise SystemExit(f"--only {' '.join(only)}: no kernel is in these modules")
    mutants: dict[str, tuple[Path, Callable[[], str], str]] = {}
    for p in modules:
        for name, (source, kernel) in generate(work, p).items():
            mutants[name] = (p, source, kernel)
    names = sorted(mutants)
    samples = {s: (sorted(random.Random(s).sample(names, size)) if size and size < len(names)
                   else names) for s in seeds}
    union = sorted(set().union(*samples.values()))
    tests = [t for t in spec["tests"] if (ROOT / t.split("::")[0]).exists()]
    log = open(out / "kernels.log", "a")
    if resume and (work / "kernel_map.json").exists():
        tmap = json.loads((work / "kernel_map.json").read_text())
    else:
        tmap = test_map(work, tests, nice, log)
    calls = kernel_calls(work, kernel_modules(work))
    durations, failed = tmap["durations"], set(tmap["failed"])
    reach = {t: closure(set(ks), calls) for t, ks in tmap["calls"].items() if t not in failed}
    stream = out / f"kernels_seed{'_'.join(map(str, seeds))}.jsonl"
    done = {}
    if resume and stream.exists():
        for line in stream.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[r["mutant"]] = r
    with open(stream, "a") as f:
        for i, name in enumerate(union):
            if name in done:
                continue
            path, source_of, kernel = mutants[name]
            mine = sorted((t for t, ks in reach.items() if kernel in ks), key=durations.get)
            if not mine:
                status, detail, seconds = "no tests", "", 0.0
            else:
                limit = 180.0 + 5.0 * sum(durations[t] for t in mine)
                status, detail, seconds = run_mutant(work, path, source_of(), mine, limit,
                                                     nice)
            r = {"mutant": name, "kernel": kernel, "status": status, "detail": detail,
                 "seconds": round(seconds, 1), "tests": len(mine)}
            done[name] = r
            f.write(json.dumps(r) + "\n")
            f.flush()
            print(f"[{i + 1}/{len(union)}] {name}: {status} ({seconds:.0f} s, {len(mine)} tests)"
                  f" {detail[:100]}", flush=True)
    for seed, chosen in samples.items():
        rows = [done[n] for n in chosen]
        counts = Counter(r["status"] for r in rows)
        k = sum(counts.get(s, 0) for s in KILLED)
        n = len(rows)
        per_module: dict[str, Counter] = {}
        for r in rows:
            per_module.setdefault(r["kernel"].rsplit(".", 1)[0], Counter())[r["status"]] += 1
        survivors = [r for r in rows if r["status"] not in KILLED]
        with open(out / f"kernels_seed{seed}_survivors.txt", "w") as sf:
            for r in survivors:
                p, source_of, _ = mutants[r["mutant"]]
                sf.write(f"=== {r['mutant']}: {r['status']}\n"
                         f"{diff_of((work / p).read_text(), source_of(), p)}\n")
        lo, hi = wilson(k, n)
        summary = {
            "package": "kernels", "seed": seed, "size": size, "only": only,
            "mutants_total": len(names), "mutants_run": n, "counts": dict(counts),
            "compile_errors": sum(r["detail"].startswith("compile") for r in rows),
            "kill_rate": k / n if n else float("nan"), "kill_rate_95ci": (lo, hi),
            "modules": {m: dict(c) for m, c in sorted(per_module.items())},
            "seconds": round(time.monotonic() - t_start), "tests": tests,
            "survivors": {r["mutant"]: r["status"] for r in survivors},
        }
        (out / f"kernels_seed{seed}.json").write_text(json.dumps(summary, indent=1))
        print(f"kernels (seed {seed}): {k / n if n else float('nan'):.1%} killed (95 % CI "
              f"{lo:.1%}-{hi:.1%}): {counts.get('killed', 0)} killed "
              f"({summary['compile_errors']} by a compile error), {counts.get('timeout', 0)} "
              f"timeout, {counts.get('survived', 0)} survived, {counts.get('no tests', 0)} "
              f"no tests of {n} run ({len(names)} generated)")
        for m, c in sorted(per_module.items()):
            km = sum(c.get(s, 0) for s in KILLED)
            print(f"    {m:40s} {km}/{sum(c.values())}  {dict(c)}")
