"""``fsglove monitor``: a live per-IMU health table for any source."""

from __future__ import annotations

import argparse
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("monitor", help="live per-IMU health table (rate, errors, staleness)")
    p.add_argument("--source", default="sim", help="sim, sim:left, serial:glove.toml, grpc://host:port, ...")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (also when no frame arrives)")
    p.add_argument("--refresh", type=float, default=0.5, help="table refresh period, s")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live

    from fsglove_sdk.cli.health_view import health_table
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.frame_queue import QueueClosed, read_in_background
    from fsglove_sdk.registry import PluginError
    from fsglove_sdk.sources import open_source
    from fsglove_sdk.stream_stats import StreamStats

    try:
        source = open_source(args.source)
    except (PluginError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    stats = StreamStats()
    console = Console()
    end = None if args.duration is None else time.monotonic() + args.duration
    frames = read_in_background(source.frames(), 1024, args.source)
    with source, Live(health_table(source.health(), stats), console=console, auto_refresh=False) as live:
        next_draw = 0.0
        while end is None or time.monotonic() < end:
            wait = args.refresh if end is None else max(0.0, min(args.refresh, end - time.monotonic()))
            try:
                frame = frames.get(wait)
            except QueueClosed:
                break
            except Exception as exc:  # the source failed or went idle: show the last table, then say why
                live.update(health_table(source.health(), stats), refresh=True)
                raise CommandFailed(f"{args.source}: {exc}") from None
            if frame is not None:
                stats.add(frame)
            now = time.monotonic()
            if now >= next_draw:
                live.update(health_table(source.health(), stats), refresh=True)
                next_draw = now + args.refresh
        live.update(health_table(source.health(), stats), refresh=True)
    if stats.frames == 0:
        raise CommandFailed(f"{args.source}: no glove frame received")
    return 0
