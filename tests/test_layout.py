"""The layout holds: the packages import one way (docs/development.md), no import cycle,
no module over 800 lines, no function over 80 lines (the two compiled loops excepted), in
the packages and the benchmarks."""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: a package (or top-level module) of gateway/ and design/, by its rank: an import goes to
#: a lower rank or stays in its own unit
RANK: dict[str, float] = {
    "gateway._version": 0,
    "gateway._lazy": 0,
    "gateway.errors": 0,
    "gateway.util": 1,
    "gateway.model": 2,
    "gateway.config": 2,
    "gateway.bus": 3,
    "gateway.observer": 4,
    "gateway.damper": 4.5,
    "gateway.runtime": 5,
    "gateway.recording": 6,
    "gateway.sim": 7,
    "gateway.offline": 7,
    "design": 8,
    "gateway.cli": 9,
    "gateway.__main__": 10,
}
#: one function each, compiled by numba, on purpose: a call inside them costs a frame in
#: the interpreted reference the tests hold them against
LONG_ON_PURPOSE = {
    ("gateway/runtime/fastpath.py", "check_step"),
    ("gateway/offline/csvparse.py", "_jit_parse"),
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted([*ROOT.glob("gateway/**/*.py"), *ROOT.glob("design/**/*.py")]):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """Every module of the project ``path`` imports, anywhere in it (functions and
    ``TYPE_CHECKING`` blocks too: an arrow is an arrow)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # ``from package import submodule`` imports the submodule; a name, the module
            subs = [f"{node.module}.{a.name}" for a in node.names]
            names = [s if s in MODULES else node.module for s in subs]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found.update(n for n in names if n in MODULES)
    return found


def _unit(module: str) -> str | None:
    for unit in sorted(RANK, key=len, reverse=True):
        if module == unit or module.startswith(unit + "."):
            return unit
    return None  # the package faces gateway/__init__ (the version) and gateway.data


GRAPH = {m: _imports(p) for m, p in MODULES.items()}


def test_no_import_cycle():
    graph = {m: {t for t in targets if t != m} for m, targets in GRAPH.items()}
    graphlib.TopologicalSorter(graph).prepare()  # CycleError names the cycle


def test_imports_point_down():
    upward = []
    for module, targets in GRAPH.items():
        src = _unit(module)
        if src is None:
            continue
        for target in targets:
            dst = _unit(target)
            if dst is not None and dst != src and RANK[dst] >= RANK[src]:
                upward.append(f"{module} -> {target}")
    assert upward == []


def test_a_module_imports_its_siblings_not_its_package_face():
    inward = [
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        for t in targets
        if MODULES[t].name == "__init__.py" and m.startswith(t + ".") and t != "gateway"
    ]
    assert inward == []


BENCH = sorted(str(p.relative_to(ROOT)) for p in ROOT.glob("bench/**/*.py"))


@pytest.mark.parametrize("where", [str(p.relative_to(ROOT)) for p in MODULES.values()] + BENCH)
def test_sizes(where):
    path = ROOT / where
    source = path.read_text()
    assert source.count("\n") <= 800
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            lines = node.end_lineno - node.lineno + 1
            if (where, node.name) not in LONG_ON_PURPOSE:
                assert lines <= 80, f"{where}:{node.lineno} {node.name}: {lines} lines"
