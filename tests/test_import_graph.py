"""The packages' imports run one way: no module of ``models`` imports, directly or through
others, a module that imports it — counting every import statement (at module level, inside a
function, under ``TYPE_CHECKING``), since a lazy import closes a loop all the same. Two threads
importing modules of a loop can deadlock (a Dask worker did: ``_DeadlockError`` on
``models.resume``); a loop also means no module of it can be read or tested alone.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _edges(package: str) -> dict[str, set[str]]:
    """Module → the modules of the same package its import statements name."""
    edges: dict[str, set[str]] = {}
    for f in sorted((ROOT / package).glob("*.py")):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                parts = node.module.split(".")
                if parts[0] == package:
                    deps |= {parts[1]} if len(parts) > 1 else {a.name for a in node.names}
            elif isinstance(node, ast.Import):
                deps |= {a.name.split(".")[1] for a in node.names if a.name.startswith(f"{package}.")}
        edges[f.stem] = deps - {f.stem}
    return edges


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import loop (as a path that ends where it starts), or None."""
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(n: str, path: list[str]) -> list[str] | None:
        state[n] = 1
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m) :] + [m]
            if state.get(m) is None and (found := visit(m, [*path, m])):
                return found
        state[n] = 2
        return None

    for n in sorted(edges):
        if state.get(n) is None and (found := visit(n, [n])):
            return found
    return None


def test_the_cycle_finder_finds_a_lazy_loop() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


# (estimators still has one: _common's save/load reach _filter_file lazily, which imports every
# filter class, each importing _common; a registry of filter classes would break it)
@pytest.mark.parametrize("package", ["models", "kinematics"])
def test_a_package_has_no_import_loop(package: str) -> None:
    edges = _edges(package)
    edges.pop("__init__", None)  # the package's front door imports its modules, none imports it
    assert edges, f"no modules read in {package}"
    assert _cycle(edges) is None, f"{package}: import loop {' -> '.join(_cycle(edges) or [])}"
