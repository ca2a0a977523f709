"""``fsglove sim``: run a simulated glove on virtual serial ports and print its config."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

TRUTH_RETAIN_S = 10.0
"""Seconds of simulator ground truth kept while ``fsglove sim`` runs."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sim",
        help="simulated glove(s) on virtual serial ports",
        description="Stream a simulated FSGlove (16 HI229s) on pty serial ports until the duration ends or Ctrl-C; "
        "prints each port's path and the glove config that reads it.",
    )
    p.add_argument("--hand", choices=("right", "left", "both"), default="right")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulation (the left glove of 'both' uses seed+1)")
    p.add_argument("--rate", type=int, default=100, help="frame rate, Hz")
    p.add_argument("--duration", type=float, default=None, help="seconds to stream (default: until Ctrl-C)")
    p.add_argument("--profile", default="hi229", help="noise profile (hi229, ideal)")
    p.add_argument("--config-out", type=Path, default=None,
                   help="write the glove config here (with 'both': NAME_right.toml and NAME_left.toml)")  # fmt: skip
    p.set_defaults(func=run)


def _config_path(base: Path | None, hand: str, both: bool) -> Path | None:
    if base is None or not both:
        return base
    return base.with_name(f"{base.stem}_{hand}{base.suffix or '.toml'}")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.driver.config import SUPPORTED_RATES_HZ, dump_config
    from fsglove_sdk.sim.glove import SimulatedGlove

    if args.rate not in SUPPORTED_RATES_HZ:
        raise CliError(f"--rate {args.rate}: not an HI229 rate; use one of {list(SUPPORTED_RATES_HZ)}")
    if args.duration is not None and args.duration <= 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    hands = ("right", "left") if args.hand == "both" else (args.hand,)
    console = Console()
    try:
        gloves = [SimulatedGlove(hand=h, rate_hz=args.rate, seed=args.seed + i, profile=args.profile,
                                 duration_s=args.duration) for i, h in enumerate(hands)]  # fmt: skip
    except ValueError as exc:
        raise CliError(str(exc)) from None
    for glove in gloves:
        # Nothing reads this command's ground truth: keep a short window so a long run stays flat in memory.
        glove.ground_truth.retain(TRUTH_RETAIN_S)
    try:
        for glove in gloves:
            glove.start()
            table = Table(title=f"{glove.glove_id} ({glove.hand.value} hand, {glove.rate_hz} Hz, {glove.profile.name})")
            table.add_column("port")
            table.add_column("IMU", justify="right")
            for port in glove.config().ports:
                table.add_row(port.url, str(port.imu))
            console.print(table)
            out = _config_path(args.config_out, glove.hand.value, len(gloves) > 1)
            if out is not None:
                try:
                    glove.write_config(out)
                except OSError as exc:
                    raise CliError(f"--config-out {out}: cannot write: {exc.strerror or exc}") from None
                console.print(f"config written to {out}")
            console.print(dump_config(glove.config()), markup=False, highlight=False)
        console.print("streaming" + (f" for {args.duration:g} s" if args.duration else "; Ctrl-C to stop"))
        while not all(g.finished for g in gloves):
            time.sleep(0.1)
        errors = [f"{g.glove_id}: {g.error}" for g in gloves if g.error is not None]
        if errors:
            raise CliError("; ".join(errors))
    finally:
        for glove in gloves:
            glove.stop()
    return 0
