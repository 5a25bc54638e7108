"""The packages' imports run one way: no module of a package imports, directly or through
others, a module that imports it — counting every import statement (at module level, inside a
function, under ``TYPE_CHECKING``), since a lazy import closes a loop all the same. Two threads
importing modules of a loop can deadlock (a Dask worker did: ``_DeadlockError`` on
``models.resume``); a loop also means no module of it can be read or tested alone.

Subpackages (``evaluation.synthetic``, ``evaluation.ingest``) are read too. A package's
``__init__`` is a module like the others: an import of a name it defines (``from estimators
import Backend``) is an edge to it, while importing a submodule (``from estimators import
saving``) is an edge to that submodule only.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules(package: str, root: Path) -> dict[str, Path]:
    """Dotted module name → file, for every module of ``package`` and of its subpackages."""
    out = {}
    for f in sorted((root / package).rglob("*.py")):
        parts = f.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _edges(package: str, root: Path = ROOT) -> dict[str, set[str]]:
    """Module → the modules of the same package its import statements name."""
    modules = _modules(package, root)
    edges: dict[str, set[str]] = {}
    for name, f in modules.items():
        here = name if f.name == "__init__.py" else name.rpartition(".")[0]  # its package
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from this module's package, level - 1 packages up
                    up = here.rsplit(".", node.level - 1)[0]
                    base = f"{up}.{base}" if base else up
                for a in node.names:  # a submodule, or a name the module (or __init__) defines
                    deps.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
            elif isinstance(node, ast.Import):
                for a in node.names:  # import pkg.sub.mod: the deepest of them that is a module
                    target = a.name
                    while target and target not in modules:
                        target = target.rpartition(".")[0]
                    deps.add(target)
        edges[name] = (deps & set(modules)) - {name}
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


def test_the_edges_name_submodules_and_names_from_a_front_door(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pkg.a import A\n")
    (pkg / "a.py").write_text("A = 1\ndef f():\n    from pkg import b\n")
    (pkg / "b.py").write_text("from pkg import A\nimport pkg.sub.c\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("from .. import a\nfrom . import d\n")
    (pkg / "sub" / "d.py").write_text("")
    edges = _edges("pkg", tmp_path)
    assert edges["pkg"] == {"pkg.a"}
    assert edges["pkg.a"] == {"pkg.b"}  # a lazy import counts
    assert edges["pkg.b"] == {"pkg", "pkg.sub.c"}  # A comes from the front door
    assert edges["pkg.sub.c"] == {"pkg.a", "pkg.sub.d"}  # relative imports resolved
    assert _cycle(edges) == ["pkg", "pkg.a", "pkg.b", "pkg"]


@pytest.mark.parametrize("package", ["kinematics", "estimators", "models", "evaluation"])
def test_a_package_has_no_import_loop(package: str) -> None:
    edges = _edges(package)
    assert len(edges) > 3, f"no modules read in {package}"
    assert _cycle(edges) is None, f"{package}: import loop {' -> '.join(_cycle(edges) or [])}"
