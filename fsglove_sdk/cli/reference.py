"""The CLI reference (``docs/cli.md``), generated from ``build_parser()`` so it cannot drift.

``python -m fsglove_sdk.cli.reference docs/cli.md`` writes it (``make docs``);
``--check`` exits 1 when the file differs from a fresh generation.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

HELP_WIDTH = 100
"""Columns the help text is wrapped at, whatever the terminal."""


@contextmanager
def _fixed_width(columns: int) -> Iterator[None]:
    # argparse wraps at shutil.get_terminal_size(), which reads $COLUMNS first.
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(columns)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def walk_commands(parser: argparse.ArgumentParser) -> Iterator[tuple[list[str], argparse.ArgumentParser, str]]:
    """``(command path, parser, one-line help)`` for ``parser`` and every subcommand below it, depth first."""

    def visit(path: list[str], p: argparse.ArgumentParser, summary: str) -> Iterator[tuple[list[str], argparse.ArgumentParser, str]]:
        yield path, p, summary
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help or "" for a in action._choices_actions}
                seen: set[int] = set()
                for name, sub in action.choices.items():
                    if id(sub) not in seen:
                        seen.add(id(sub))
                        yield from visit(path + [name], sub, helps.get(name, ""))

    yield from visit([parser.prog], parser, parser.description or "")


def command_help(parser: argparse.ArgumentParser, columns: int = HELP_WIDTH) -> str:
    """``parser``'s ``--help`` text wrapped at ``columns``."""
    with _fixed_width(columns):
        return parser.format_help()


def cli_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The Markdown reference of every command of ``parser`` (default: the ``fsglove`` CLI)."""
    if parser is None:
        from fsglove_sdk.cli.main import build_parser

        parser = build_parser()
    commands = list(walk_commands(parser))
    lines = [
        "# CLI reference",
        "",
        "Generated from the parser itself by `make docs` (`python -m fsglove_sdk.cli.reference docs/cli.md`);",
        "a test fails when this file and the CLI disagree. Each section is the command's `--help`.",
        "",
        "| command | what it does |",
        "|---|---|",
    ]
    for path, _, summary in commands[1:]:
        anchor = "-".join(path).lower()
        lines.append(f"| [`{' '.join(path)}`](#{anchor}) | {summary.replace('|', '∣')} |")
    for path, sub, _ in commands:
        lines += ["", f"## {' '.join(path)}", "", "```text", command_help(sub).rstrip(), "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fsglove_sdk.cli.reference", description=__doc__.splitlines()[0])
    ap.add_argument("output", type=Path, help="Markdown file to write (docs/cli.md)")
    ap.add_argument("--check", action="store_true", help="do not write; exit 1 if the file is out of date")
    args = ap.parse_args(argv)
    text = cli_reference()
    if args.check:
        current = args.output.read_text() if args.output.is_file() else ""
        if current != text:
            print(f"{args.output} is out of date; run 'make docs'", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
