"""``fsglove retarget``: hand frames → robot joint commands (the ``fsglove-retarget`` plugin).

Offline: ``fsglove retarget rec.npz --robot leap_right -o out.npz|.csv|.mcap``.
Live: ``fsglove retarget --source sim --profile me.json --robot leap_right --udp 127.0.0.1:9870``.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("retarget", help="retarget hand frames onto a robot hand (LEAP or a URDF hand)")
    p.add_argument("input", nargs="?", help="hand-frame recording (.npz) to retarget offline")
    p.add_argument("--robot", default="leap_right", help="leap_right, leap_left, or a robot config .toml (default leap_right)")
    p.add_argument("-o", "--output", help="offline output: .npz, .csv or .mcap")
    p.add_argument("--source", help="live glove source (e.g. sim, serial:glove.toml)")
    p.add_argument("--profile", help="calibration profile JSON for the live source")
    p.add_argument("--udp", metavar="HOST:PORT", help="live: send each command as JSON over UDP")
    p.add_argument("--frames", type=int, default=0, help="live: stop after this many frames (0: until closed)")
    p.set_defaults(func=run)


def _offline(args: argparse.Namespace, retargeter, CliError) -> int:
    from fsglove_retarget.outputs import write_results
    from fsglove_retarget.recording import load_hand_frames

    if not args.output:
        raise CliError("offline retargeting needs -o OUTPUT (.npz, .csv or .mcap)")
    if args.input.endswith(".mcap"):
        raise CliError(f"{args.input}: reading MCAP recordings is not supported yet; export the hand frames to .npz")
    try:
        frames = load_hand_frames(args.input)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    results = []
    for i, frame in enumerate(frames, 1):
        results.append(retargeter.step(frame))
        if i % 100 == 0 or i == len(frames):
            print(f"\rretarget {i}/{len(frames)} frames", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    try:
        write_results(args.output, retargeter.config.name, results)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    bad = sum(not (r.diagnostics.valid_input and r.diagnostics.solver_ok) for r in results)
    print(f"wrote {len(results)} frames to {args.output} ({bad} held on bad input)")
    return 0


def _live(args: argparse.Namespace, retargeter, CliError) -> int:
    from fsglove_retarget.outputs import UdpJointSender, parse_address, result_message

    from fsglove_sdk.calibration.profile import load_profile
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.sources import open_source

    if not args.profile:
        raise CliError("live retargeting needs --profile (a calibration profile JSON)")
    try:
        profile = load_profile(args.profile)
        address = parse_address(args.udp) if args.udp else None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    tracker = HandTracker(profile, load_hand_model(profile.hand))
    sender = UdpJointSender(*address, retargeter.config.name) if address else None
    n = 0
    try:
        with open_source(args.source) as source:
            for hand_frame in tracker.stream(source.frames()):
                result = retargeter.step(hand_frame)
                if sender is not None:
                    sender.send(result)
                else:
                    import json

                    print(json.dumps(result_message(result, retargeter.config.name)))
                n += 1
                if args.frames and n >= args.frames:
                    break
    finally:
        if sender is not None:
            sender.close()
    return 0


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.cli.main import CliError

    if bool(args.input) == bool(args.source):
        raise CliError("give either a recording to retarget offline or --source for live retargeting")
    try:
        from fsglove_retarget.config import RobotConfigError
        from fsglove_retarget.retargeter import MinkRetargeter
    except ModuleNotFoundError as exc:
        raise CliError(f"the retarget plugin is not installed ({exc.name}); install fsglove-retarget") from None
    try:
        retargeter = MinkRetargeter(args.robot)
    except RobotConfigError as exc:
        raise CliError(str(exc)) from None
    return _offline(args, retargeter, CliError) if args.input else _live(args, retargeter, CliError)
