"""The Python examples of the README and of docs/*.md run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), flags=re.S)


BLOCKS = _blocks(README)
DOC_BLOCKS = [(p.name, k, code) for p in DOCS for k, code in enumerate(_blocks(p))]


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_python_block_runs(k: int, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = compile(BLOCKS[k], f"README.md[python block {k}]", "exec")
    exec(code, {"__name__": f"readme_{k}"})  # the project's own documentation, not user data


@pytest.mark.parametrize(("doc", "k", "code"), DOC_BLOCKS, ids=[f"{d}-{k}" for d, k, _ in DOC_BLOCKS])
def test_docs_python_block_runs(doc: str, k: int, code: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"docs/{doc}[python block {k}]", "exec"), {"__name__": f"docs_{k}"})
