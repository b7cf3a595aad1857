"""Imports go one way: common, vision, models -> controllers (laws) -> diagrams (LeafSystems)
-> simulation (the core) -> experiments (studies and commands) -> run.py.

The test walks every project module's imports (module level and inside functions) with `ast`
and fails on an upward edge, on an edge between two packages of the same layer, and on an
import cycle between modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {
    "common": 0,
    "vision": 1,
    "models": 1,
    "controllers": 2,
    "diagrams": 3,
    "simulation": 4,
    "experiments": 5,
    "run": 6,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    mods = {"run": ROOT / "run.py"}
    for pkg in LAYERS:
        if (ROOT / pkg).is_dir():
            for p in (ROOT / pkg).rglob("*.py"):
                mods[module_name(p)] = p
    return mods


def imports_of(path: Path, known: set[str]) -> set[str]:
    """Project modules `path` imports (the longest known prefix of each imported name)."""
    out = set()
    tree = ast.parse(path.read_text(), str(path))
    type_only = {id(n) for node in ast.walk(tree) if _is_type_checking_block(node)
                 for n in ast.walk(node)}
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in known:
                    out.add(cand)
                    break
    return out


def _is_type_checking_block(node: ast.AST) -> bool:
    """`if TYPE_CHECKING:` (annotation-only imports, never executed)."""
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Name)
            and node.test.id == "TYPE_CHECKING")


def graph() -> dict[str, set[str]]:
    mods = project_modules()
    known = set(mods)
    return {m: imports_of(p, known) - {m} for m, p in mods.items()}


def layer(mod: str) -> tuple[str, int]:
    top = mod.split(".")[0]
    return top, LAYERS[top]


def back_edges(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, deps in g.items():
        pa, la = layer(a)
        for b in deps:
            pb, lb = layer(b)
            if lb > la or (lb == la and pa != pb):
                bad.append(f"{a} (layer {la}) imports {b} (layer {lb})")
    return sorted(bad)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in g:
        if v not in index:
            visit(v)
    return out


def test_no_upward_or_sideways_import():
    assert back_edges(graph()) == []


def test_no_import_cycle():
    assert cycles(graph()) == []


@pytest.mark.parametrize(
    "edges, expect_back, expect_cycle",
    [
        ({"vision.a": {"controllers.b"}, "controllers.b": set()}, True, False),  # upward
        ({"vision.a": {"models.b"}, "models.b": set()}, True, False),  # sideways
        ({"controllers.a": {"vision.b"}, "vision.b": set()}, False, False),  # downward
        ({"vision.a": {"vision.b"}, "vision.b": {"vision.a"}}, False, True),  # a cycle
    ],
)
def test_the_checks_catch_planted_edges(edges, expect_back, expect_cycle):
    assert bool(back_edges(edges)) is expect_back
    assert bool(cycles(edges)) is expect_cycle
