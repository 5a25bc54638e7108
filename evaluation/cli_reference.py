"""The command-line reference page, made from the argparse parser itself so it cannot drift.

``docs/cli.md`` is this module's output; a test compares the two, so a changed option fails the
suite until the page is regenerated::

    python -m evaluation.cli_reference --write docs/cli.md     # or: make docs

The help texts are rendered at a fixed width (:data:`WIDTH`), whatever the terminal, so the page
is the same on every machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evaluation.cli import PROG, build_parser

#: Columns of the rendered help (argparse otherwise follows the terminal's width).
WIDTH = 100

_INTRO = f"""# Command-line reference

Every subcommand of `{PROG}` (also `python -m evaluation`), as `--help` prints it. This page is
generated from the parser (`python -m evaluation.cli_reference --write docs/cli.md`, or
`make docs`); a test fails when it and the parser differ. User errors end with exit code 2 and
one line naming the file, field or option; `--debug` shows the traceback instead. An
interrupted run ends with exit code 130 and says how to `--resume`.
"""


def _fixed_width(parser: argparse.ArgumentParser) -> None:
    """Give ``parser`` a formatter of :data:`WIDTH` columns, keeping its formatter class."""
    cls = parser.formatter_class
    parser.formatter_class = lambda prog: cls(prog, width=WIDTH)


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:  # argparse keeps its subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices.items())
    return []


def render() -> str:
    """The whole reference page as Markdown."""
    parser = build_parser()
    subs = _subcommands(parser)
    for p in [parser, *(s for _, s in subs)]:
        _fixed_width(p)
    parts = [_INTRO, f"## `{PROG}`\n", "```text\n" + parser.format_help().rstrip() + "\n```\n"]
    for name, sub in subs:
        parts += [f"## `{PROG} {name}`\n", "```text\n" + sub.format_help().rstrip() + "\n```\n"]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.cli_reference", description=__doc__.split("\n")[0])
    ap.add_argument("--write", metavar="FILE", type=Path, help="write the page to FILE (default: print it)")
    args = ap.parse_args(argv)
    page = render()
    if args.write is None:
        sys.stdout.write(page)
    else:
        args.write.write_text(page, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
