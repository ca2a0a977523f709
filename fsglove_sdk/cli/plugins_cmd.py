"""``fsglove plugins``: what is installed in each plugin group, with versions and load errors."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plugins", help="list installed plugins and their load status")
    p.add_argument("--group", help="only this entry-point group (e.g. fsglove.exporters)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.registry import discover

    infos = discover(args.group)
    table = Table(title="fsglove plugins")
    for col in ("name", "group", "distribution", "version", "status"):
        table.add_column(col)
    for info in infos:
        status = "[green]ok[/green]" if info.ok else f"[red]error[/red]: {info.error}"
        table.add_row(info.name, info.group, info.distribution, info.version, status)
    Console().print(table)
    return 0 if all(i.ok for i in infos) else 1
