"""The ``fsglove`` command line.

Each subcommand lives in its own module of this package exposing
``register(subparsers)``; it sets ``func`` on its parser to a callable taking
the parsed ``argparse.Namespace`` and returning an exit code. Modules are
imported when the CLI starts, and each keeps its heavy imports inside ``func``.

Exit codes: 0 success, 2 a usage error (bad option, bad value: ``CliError``), 1 a
runtime failure (``CommandFailed``, or any unexpected exception), 130 Ctrl-C.
Every error is one line on stderr; ``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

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
    "fsglove_sdk.cli.teleop_cmd",
    "fsglove_sdk.cli.sim_leap_cmd",
    "fsglove_sdk.cli.trackers_cmd",
    "fsglove_sdk.cli.demo_cmd",
    "fsglove_sdk.cli.view_cmd",
    "fsglove_sdk.cli.report_cmd",
    "fsglove_sdk.cli.recover_cmd",
    "fsglove_sdk.cli.batch_cmd",
    "fsglove_sdk.cli.stream_cmd",
)


class CliError(Exception):
    """A usage error (an option or value the command cannot use): printed as one line, exit code 2."""


class CommandFailed(CliError):
    """A runtime failure (a device, file or peer that did not do what was asked): one line, exit code 1."""


def build_parser() -> argparse.ArgumentParser:
    """The full ``fsglove`` parser with every available subcommand."""
    parser = argparse.ArgumentParser(prog="fsglove", description="FSGlove SDK command line.")
    parser.add_argument("--version", action="version", version=f"fsglove-sdk {__version__}")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an error")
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
        if args.debug:
            traceback.print_exc()
        print(f"fsglove {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 1 if isinstance(exc, CommandFailed) else 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # the last line of defence: one line, not a traceback, unless --debug
        if args.debug:
            traceback.print_exc()
        hint = "" if args.debug else " (run with --debug for the traceback)"
        print(f"fsglove {args.command}: error: {type(exc).__name__}: {_one_line(str(exc))}{hint}", file=sys.stderr)
        return 1


def _one_line(text: str, limit: int = 500) -> str:
    line = " ".join(text.split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


if __name__ == "__main__":
    # Run the imported module's main: under ``python -m`` this file is ``__main__``, and its own
    # ``CliError`` would not be the class the commands import and raise.
    from fsglove_sdk.cli.main import main as _main

    sys.exit(_main())
