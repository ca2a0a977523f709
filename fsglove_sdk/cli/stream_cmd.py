"""``fsglove stream``: the calibrated hand, live, into the tools people already use.

One live pipeline (DESIGN §12): the source's glove frames → ``HandStage`` →
optional ``RetargetStage`` → live senders, each a pipeline sink in its own thread
behind a drop-oldest queue. Senders are plugins of the ``fsglove.exporters``
group that declare ``live = True`` and take an address instead of a file:
``--foxglove [HOST:PORT]`` serves Foxglove's WebSocket protocol (plugin
``foxglove_ws``, default 127.0.0.1:8765), ``--vmc [HOST:PORT]`` sends the VMC
protocol over OSC/UDP (plugin ``vmc``, default 127.0.0.1:39539). Frames older
than 100 ms when taken are skipped (the newest frame matters live; ``--max-age``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from typing import Any

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.pipeline import LIVE_MAX_AGE_S

SENDERS = (("foxglove", "foxglove_ws", "127.0.0.1:8765"), ("vmc", "vmc", "127.0.0.1:39539"))
"""``(option, plugin name, default address)`` of each live sender."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "stream",
        help="stream the live hand to Foxglove (WebSocket) or VMC receivers (VSeeFace, Unity, Unreal)",
        description="Calibrate a glove source with a profile and stream the hand live: to Foxglove over its "
        "WebSocket protocol (transforms, mesh, IMU health, robot joints) and/or as VMC (OSC over UDP).",
    )
    p.add_argument("--source", required=True, help="glove source (see fsglove monitor), e.g. sim:right or grpc://pi:50051")
    p.add_argument("--profile", required=True, help="calibration profile (.json) of the source's hand")
    add_sender_arguments(p)
    p.add_argument("--robot", default="none", help="retarget onto this robot too (leap_right, leap_left, a config .toml; default none)")
    p.add_argument("--option", action="append", default=[], metavar="SENDER.KEY=VALUE",
                   help="sender option, e.g. foxglove.mesh_rate_hz=5 (VALUE parsed as JSON when it can be)")  # fmt: skip
    p.add_argument("--max-age", type=float, default=LIVE_MAX_AGE_S,
                   help=f"skip frames older than this since serial arrival, s (default {LIVE_MAX_AGE_S:g}; 0 keeps every "
                        "frame, e.g. for a replayed recording, whose frames keep their recorded times)")  # fmt: skip
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--mano-dir", help="directory with MANO_RIGHT.pkl / MANO_LEFT.pkl (default: open model)")
    p.set_defaults(func=run)


def add_sender_arguments(p: argparse.ArgumentParser, options: tuple[str, ...] = tuple(o for o, _, _ in SENDERS)) -> None:
    """``--foxglove [HOST:PORT]`` etc. for the live senders named in ``options`` (what ``view`` and ``teleop`` share)."""
    for option, plugin, default in SENDERS:
        if option in options:
            p.add_argument(f"--{option}", nargs="?", const=default, default=None, metavar="HOST:PORT",
                           help=f"send the live hand with the '{plugin}' plugin (default address {default})")  # fmt: skip


def open_senders(args: argparse.Namespace, model: Any, hand: HandSide | None, robot: bool,
                 options: Mapping[str, Mapping[str, object]] | None = None, command: str = "stream") -> list[Any]:  # fmt: skip
    """The live senders ``args`` asks for (``--foxglove``, ``--vmc``), opened; each prints where it sends.

    Args:
        args: Parsed arguments; a sender's option absent or None is not opened.
        model: The hand model (``HandModelData``) the senders draw with.
        hand: The stream's hand: its channels exist from the start (None: from its first frame).
        robot: Whether the frames will carry retargeted robot joints.
        options: Sender option name → plugin options (``--option foxglove.mesh_rate_hz=5``).
        command: The command's name, for the printed lines.

    Raises:
        CliError: A plugin that is missing or not live, or an address it cannot use; the
            senders opened before it are closed.
    """
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS
    from fsglove_sdk.registry import PluginError, load

    sinks: list[Any] = []
    try:
        for option, plugin, _ in SENDERS:
            address = getattr(args, option, None)
            if address is None:
                continue
            try:
                cls = load(GROUP_EXPORTERS, plugin)
            except PluginError as exc:
                raise CliError(f"--{option}: {exc}") from None
            if not getattr(cls, "live", False):
                raise CliError(f"--{option}: plugin {plugin!r} is not a live sender")
            try:
                sinks.append(cls(address, {"model": model, "hands": [hand.value] if hand is not None else [], "robot": robot,
                                           **(options or {}).get(option, {})}))  # fmt: skip
            except (ValueError, OSError) as exc:
                raise CliError(f"--{option} {address}: {exc}") from None
            print(f"fsglove {command}: {option} → {getattr(sinks[-1], 'url', address)}", flush=True)
    except BaseException:
        for sink in sinks:
            sink.close()
        raise
    return sinks


def sender_options(pairs: list[str]) -> dict[str, dict[str, object]]:
    """``SENDER.KEY=VALUE`` pairs → ``{sender option name: {key: value}}``."""
    import json

    from fsglove_sdk.cli.main import CliError

    names = [option for option, _, _ in SENDERS]
    out: dict[str, dict[str, object]] = {name: {} for name in names}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        sender, dot, field = key.partition(".")
        if not eq or not dot or not field or sender not in names:
            raise CliError(f"--option {pair!r}: expected SENDER.KEY=VALUE with SENDER one of {', '.join(names)}")
        try:
            out[sender][field] = json.loads(value)
        except json.JSONDecodeError:
            out[sender][field] = value
    return out


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.hand.resolve import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.pipeline import HandStage, Pipeline, RetargetStage
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import PluginError, load
    from fsglove_sdk.sources import open_source

    if all(getattr(args, option) is None for option, _, _ in SENDERS):
        raise CliError("nothing to stream to: give --foxglove and/or --vmc")
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    if not args.max_age >= 0:
        raise CliError(f"--max-age must be >= 0, got {args.max_age}")
    if args.frames is not None and args.frames < 1:
        raise CliError(f"--frames must be >= 1, got {args.frames}")
    options = sender_options(args.option)
    try:
        profile = load_profile(args.profile)
        model = load_hand_model(profile.hand, mano_dir=args.mano_dir)
    except (ProfileError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    stages: list = [HandStage(HandTracker(profile, model))]
    if args.robot != "none":
        try:
            stages.append(RetargetStage(load(GROUP_RETARGETERS, "mink")(args.robot, model=model)))
        except (PluginError, ValueError, OSError) as exc:
            raise CliError(f"--robot {args.robot}: {exc}") from None
    sinks = open_senders(args, model, profile.hand, args.robot != "none", options)
    try:
        source = open_source(args.source)
    except (PluginError, ValueError, OSError) as exc:
        for sink in sinks:
            sink.close()
        raise CliError(str(exc)) from None
    pipeline = Pipeline(stages, sinks, max_frames=args.frames, deadline_s=args.duration, max_age_s=args.max_age or None)
    try:
        with source:
            report = pipeline.run(source.frames())
    except KeyboardInterrupt:
        return 130
    print(f"fsglove stream: {report.frames_out} frames in {report.wall_s:.1f} s, latency p50 {report.latency_ms(50):.1f} ms "
          f"p99 {report.latency_ms(99):.1f} ms, {report.too_old} too old, dropped {report.sink_dropped}")  # fmt: skip
    if report.too_old and not report.frames_out:
        print(f"fsglove stream: every frame was older than {args.max_age:g} s when taken (a replayed recording keeps its "
              "recorded times: pass --max-age 0)", file=sys.stderr)  # fmt: skip
    for name, error in report.sink_errors.items():
        print(f"fsglove stream: {name}: {error}", file=sys.stderr)
    if report.ended_by == "idle":
        raise CommandFailed(report.idle_error)
    return 1 if report.sink_errors else 0
