"""``fsglove recover``: give an unfinished or damaged MCAP recording its summary back.

A recorder that was killed leaves a file that stream readers read up to its last
chunk but seeking readers (the ``mcap`` library's ``make_reader``, Foxglove)
refuse. ``recover`` rewrites it with a complete summary, skipping damaged chunks.
The new file is written under a temporary name and renamed over the target only
when it is complete, so the original is never lost.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "recover",
        help="rewrite a killed or damaged MCAP recording so every reader opens it",
        description="Copy every intact record of an MCAP file into a complete one (summary, indexes, footer). "
        "Without -o the file is replaced in place once the copy is complete.",
    )
    p.add_argument("recording", type=Path, help="the .mcap file")
    p.add_argument("-o", "--output", type=Path, default=None, help="write here instead of replacing the recording")
    p.add_argument("--force", action="store_true", help="replace an existing --output file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.cli.outputs import PendingOutput, check_output

    try:
        from fsglove_exporters.mcap_reader import RecordingError
        from fsglove_exporters.recover import recover
    except ImportError:
        raise CliError("recover needs the fsglove-exporters plugin (pip install fsglove-exporters)") from None
    if not args.recording.is_file():
        raise CliError(f"{args.recording}: no such recording")
    target = args.recording if args.output is None else args.output
    if args.output is not None:
        check_output(args.output, [args.recording], args.force)
    pending = PendingOutput(target)
    try:
        report = recover(args.recording, pending.path)
    except RecordingError as exc:
        pending.discard()
        raise CliError(str(exc)) from None
    except OSError as exc:
        pending.discard()
        raise CommandFailed(f"{target}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        pending.discard()
        raise
    pending.commit()
    state = "unfinished" if report.truncated else "complete"
    print(f"{args.recording} ({state}): {report.messages} messages, {report.metadata} metadata records, "
          f"{report.attachments} attachments → {target}")  # fmt: skip
    for d in report.damage:
        print(f"skipped a damaged record at byte {d.offset}: {d.reason}")
    if report.skipped_messages:
        print(f"skipped {report.skipped_messages} messages whose channel record was lost")
    return 0
