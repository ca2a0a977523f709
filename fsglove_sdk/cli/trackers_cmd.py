"""``fsglove trackers``: list installed dorsal trackers, or monitor one."""

from __future__ import annotations

import argparse
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("trackers", help="dorsal trackers: list installed ones, monitor one",
                              description="List the installed tracker plugins, or print a tracker's poses and health.")  # fmt: skip
    sub = p.add_subparsers(dest="trackers_command", metavar="ACTION")
    ls = sub.add_parser("list", help="installed tracker plugins")
    ls.set_defaults(func=run_list)
    mon = sub.add_parser("monitor", help="print a tracker's rigid bodies, poses and health")
    mon.add_argument("--tracker", required=True, help="e.g. natnet://127.0.0.1, udp-json://0.0.0.0:9763, sim:duration=5")
    mon.add_argument("--duration", type=float, default=None, help="seconds to monitor (default: until Ctrl-C or the end)")
    mon.add_argument("--every", type=float, default=1.0, help="seconds between reports")
    mon.set_defaults(func=run_monitor)
    p.set_defaults(func=lambda args: p.print_help() or 1)


def run_list(args: argparse.Namespace) -> int:
    from fsglove_sdk.plugin_api import GROUP_TRACKERS
    from fsglove_sdk.registry import discover

    infos = discover(GROUP_TRACKERS)
    if not infos:
        print("no tracker plugins installed (pip install fsglove-trackers)")
        return 0
    for info in infos:
        status = (getattr(info.obj, "description", "") or "ok") if info.ok else f"unusable: {info.error}"
        print(f"{info.name:10s} {info.distribution} {info.version}  {status}")
    return 0


def _report(tracker: object, last: dict[str, object]) -> None:
    health = tracker.health() if hasattr(tracker, "health") else None
    if health is not None:
        print(f"{health.tracker}: {health.rate_hz:.1f} Hz, {health.poses} poses, {health.invalid} invalid, "
              f"{health.dropouts} dropouts, {health.duplicates} duplicates, {health.bad_packets} bad packets"
              + (f", last error: {health.last_error}" if health.last_error else ""))  # fmt: skip
    for body, pose in last.items():
        p, q = pose.world_p_body, pose.world_q_body  # type: ignore[attr-defined]
        print(f"  {body}: p=[{p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f}] m  q=[{q[0]:+.4f} {q[1]:+.4f} {q[2]:+.4f} {q[3]:+.4f}]"
              f"{'' if pose.valid else '  (lost)'}")  # type: ignore[attr-defined]  # fmt: skip


def run_monitor(args: argparse.Namespace) -> int:
    import threading

    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.registry import PluginError
    from fsglove_sdk.tracking import open_tracker

    try:
        tracker = open_tracker(args.tracker)
    except (PluginError, ValueError, OSError, TimeoutError, RuntimeError) as exc:
        raise CliError(f"--tracker {args.tracker}: {exc}") from None
    last: dict[str, object] = {}
    done = threading.Event()

    def read() -> None:
        for pose in tracker.poses():
            last[pose.body] = pose
            if done.is_set():
                return
        done.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    print(f"rigid bodies: {', '.join(tracker.rigid_bodies()) or '(none announced)'}")
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not done.is_set() and (end is None or time.monotonic() < end):
            done.wait(args.every if end is None else max(0.0, min(args.every, end - time.monotonic())))
            _report(tracker, dict(last))
    finally:
        done.set()
        tracker.close()
        reader.join(timeout=2.0)
    return 0
