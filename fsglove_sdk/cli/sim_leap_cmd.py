"""``fsglove sim-leap``: a simulated LEAP hand bus (16 Dynamixel servos) on a pty; prints its port.

The bus comes from the robot-output plugin that drives the robot (``fsglove.robot_outputs``),
so ``fsglove teleop --port <printed port>`` runs the real driver against it.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim-leap", help="start a simulated LEAP hand bus on a pty and print its port",
                              description="Simulate the 16 Dynamixel servos of a LEAP hand (Protocol 2.0 on a pty, "
                              "first-order servo dynamics and current) until Ctrl-C or --duration; prints the port "
                              "on the first line of stdout.")  # fmt: skip
    p.add_argument("--robot", default="leap_right", help="robot to simulate (default leap_right)")
    p.add_argument("--missing", default="", help="servo IDs that do not answer, comma separated (e.g. 5,12)")
    p.add_argument("--corrupt-every", type=int, default=0, help="corrupt every n-th status packet (0: never)")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.cli.teleop_cmd import robot_output_class

    try:
        missing = tuple(int(v) for v in args.missing.split(",") if v.strip())
    except ValueError:
        raise CliError(f"--missing {args.missing!r}: expected servo IDs like 5,12") from None
    cls = robot_output_class(args.robot, None)
    try:
        bus = cls.simulator(args.robot, {"missing_ids": missing, "corrupt_every": args.corrupt_every})
    except (NotImplementedError, ValueError) as exc:
        raise CliError(str(exc)) from None
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with bus:
            print(bus.port, flush=True)
            print(f"simulated {args.robot} bus on {bus.port}; Ctrl-C to stop", file=sys.stderr, flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while deadline is None or time.monotonic() < deadline:
                time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
