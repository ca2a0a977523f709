"""The ``fsglove`` command line.

Each subcommand lives in its own module of this package exposing
``register(subparsers)``; it sets ``func`` on its parser to a callable taking
the parsed ``argparse.Namespace`` and returning an exit code. Modules are
imported when the CLI starts, and each keeps its heavy imports inside ``func``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fsglove_sdk import __version__

COMMAND_MODULES = (
    "fsglove_sdk.cli.sim_cmd",
    "fsglove_sdk.cli.imu_cmd",
    "fsglove_sdk.cli.monitor_cmd",
    "fsglove_sdk.cli.serve_cmd",
    "fsglove_sdk.cli.plugins_cmd",
    "fsglove_sdk.cli.model_cmd",
    "fsglove_sdk.cli.calibrate_cmd",
    "fsglove_sdk.cli.profile_cmd",
    "fsglove_sdk.cli.record_cmd",
    "fsglove_sdk.cli.export_cmd",
    "fsglove_sdk.cli.retarget_cmd",
    "fsglove_sdk.cli.trackers_cmd",
    "fsglove_sdk.cli.demo_cmd",
    "fsglove_sdk.cli.view_cmd",
    "fsglove_sdk.cli.report_cmd",
)


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    """The full ``fsglove`` parser with every available subcommand."""
    parser = argparse.ArgumentParser(prog="fsglove", description="FSGlove SDK command line.")
    parser.add_argument("--version", action="version", version=f"fsglove-sdk {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"fsglove {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
