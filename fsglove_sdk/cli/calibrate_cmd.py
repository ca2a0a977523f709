"""``fsglove calibrate``: the guided calibration on any source, saved as a profile."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("calibrate", help="guided DiffHCal calibration; writes a profile")
    p.add_argument("--source", default="sim:right,script=calibration", help="glove source (see fsglove monitor)")
    p.add_argument("-o", "--output", required=True, help="profile file to write (.json)")
    p.add_argument("--user", default="", help="name stored in the profile")
    p.add_argument("--hand-length-mm", type=float, help="ruler: wrist crease to middle fingertip, mm")
    p.add_argument("--hand-breadth-mm", type=float, help="ruler: across the knuckles of fingers 2-5, mm")
    p.add_argument("--no-shape", action="store_true", help="skip shape calibration (β = 0)")
    p.add_argument("--mano-dir", help="directory with MANO_RIGHT.pkl / MANO_LEFT.pkl (default: open model)")
    p.add_argument("--timeout", type=float, default=180.0, help="give up after this many seconds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    from fsglove_sdk.calibration.calibrate import CalibrationRefused, calibrate
    from fsglove_sdk.calibration.profile import save_profile
    from fsglove_sdk.calibration.session import CalibrationSession
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.hand.measurements import HandMeasurements
    from fsglove_sdk.hand.resolve import load_hand_model
    from fsglove_sdk.registry import PluginError
    from fsglove_sdk.sources import open_source

    try:
        measurements = None
        if args.hand_length_mm or args.hand_breadth_mm:
            measurements = HandMeasurements(
                length_m=args.hand_length_mm / 1e3 if args.hand_length_mm else None,
                breadth_m=args.hand_breadth_mm / 1e3 if args.hand_breadth_mm else None,
            )
        source = open_source(args.source)
    except (PluginError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    console = Console()
    session = CalibrationSession()
    deadline = time.monotonic() + args.timeout
    hand = None
    with source, Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[note]}"), console=console) as bar:
        task = bar.add_task("starting", total=1.0, note="")
        for frame in source.frames():
            hand = frame.hand
            progress = session.feed(frame)
            bar.update(task, description=f"{progress.index + 1}/{len(session.steps)} {progress.step.name}",
                       completed=progress.progress, note=progress.message[:90])  # fmt: skip
            if session.complete or time.monotonic() > deadline:
                break
    if not session.complete:
        raise CliError(f"calibration not finished: stopped at step {session.current.name!r} ({session.current.instruction})")
    try:
        model = load_hand_model(hand, mano_dir=args.mano_dir)
        result = calibrate(session.capture, model, measurements=measurements, user=args.user, solve_shape=not args.no_shape)
    except CalibrationRefused as exc:
        raise CliError(f"calibration refused: {exc}") from None
    path = save_profile(result.profile, args.output)
    res = result.profile.residuals
    worst = max(max(v) for v in res["hold_residual_deg"].values())
    console.print(
        f"[green]profile written[/green] {path}  (hand {result.profile.hand.value}, model {model.name}, "
        f"worst hold residual {worst:.1f}°, heading spread {res['heading_spread_deg']:.1f}°, "
        f"compute {result.compute_ms:.0f} ms)"
    )
    return 0
