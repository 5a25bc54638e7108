"""docs/cli.md is what the parser prints: a changed option fails here until ``make docs``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from evaluation.cli import build_parser
from evaluation.cli_reference import WIDTH, render

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "cli.md"

# argparse's layout of a help text changes between Python versions (3.13 reworded option
# lists); the page is generated on the project's Python.
_same_argparse = pytest.mark.skipif(
    sys.version_info[:2] not in ((3, 10), (3, 11), (3, 12)), reason="argparse formats help differently"
)


@_same_argparse
def test_the_page_equals_what_the_parser_prints() -> None:
    assert PAGE.read_text(encoding="utf-8") == render(), "docs/cli.md is stale: run `make docs`"


def test_every_subcommand_and_option_is_on_the_page() -> None:
    """Independent of the rendering: walk the parser and look for each name on the page."""
    page = PAGE.read_text(encoding="utf-8")
    parser = build_parser()
    subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices
    assert len(subs) >= 10
    for name, sub in subs.items():
        assert f"## `teleop-intent {name}`" in page, name
        section = page.split(f"## `teleop-intent {name}`")[1].split("\n## ")[0]
        for action in sub._actions:
            for flag in action.option_strings:
                assert flag in section, f"{name}: {flag} missing"


def test_the_page_does_not_follow_the_terminal(monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "40")
    narrow = render()
    monkeypatch.setenv("COLUMNS", "250")
    assert render() == narrow
    blocks = [block.split("```")[0] for block in narrow.split("```text")[1:]]
    assert max(len(line) for block in blocks for line in block.split("\n")) <= WIDTH
