"""``fsglove report``: pictures of a recording — residuals, joint angles or errors, posed mesh, robot hand."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="draw a recording: calibration residuals, joint angles/errors, posed mesh, retargeted robot hand",
        description="Replay a recording's glove frames through its calibration profile (or --profile) and write PNG "
        "pictures and report.md. Accuracy against ground truth is drawn when a ground-truth .npz is given or found "
        "next to the recording (take.mcap → take.truth.npz); otherwise the report says it could not be measured.",
    )
    p.add_argument("recording", type=Path, help="an .mcap file written by 'fsglove record'")
    p.add_argument("--profile", action="append", default=[], type=Path,
                   help="calibration profile (repeatable; default: the profiles stored in the recording)")  # fmt: skip
    p.add_argument("-o", "--out", type=Path, default=None, help="folder for the pictures (default: <recording>_report)")
    p.add_argument("--truth", type=Path, default=None,
                   help="ground-truth .npz (host_time_ns, pose[, betas]); default: <recording>.truth.npz if present")  # fmt: skip
    p.add_argument("--hand", choices=("right", "left"), default=None, help="only this hand")
    p.add_argument("--poses", type=int, default=4, help="poses in the mesh picture (default 4)")
    p.add_argument("--no-robot", action="store_true", help="skip the retargeted robot hand picture")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.report import ReportError, report_recording

    if args.poses < 1:
        raise CliError(f"--poses must be at least 1, got {args.poses}")
    out = args.out or args.recording.with_name(args.recording.stem + "_report")
    try:
        profiles = [load_profile(p) for p in args.profile]
        sets = report_recording(args.recording, out, profiles, args.truth, args.hand, None if args.no_robot else "auto", args.poses)
    except ImportError:
        raise CliError("reading recordings needs the fsglove-exporters plugin (pip install fsglove-exporters)") from None
    except (ReportError, ProfileError) as exc:
        raise CliError(str(exc)) from None
    for s in sets:
        print(f"{s.hand.value} hand: " + ", ".join(f"{k} {v}" for k, v in s.summary.items()))
        for note in s.notes:
            print(f"  note: {note}")
        for path in s.pictures.values():
            print(f"  wrote {path}")
    print(f"wrote {out / 'report.md'}")
    return 0
