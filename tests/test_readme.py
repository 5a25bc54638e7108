"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_python_block_runs(k: int, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = compile(BLOCKS[k], f"README.md[python block {k}]", "exec")
    exec(code, {"__name__": f"readme_{k}"})  # the project's own documentation, not user data
