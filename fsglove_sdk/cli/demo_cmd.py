"""``fsglove demo``: the simulated glove end to end, with a summary against ground truth."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="simulated glove → serial driver → calibration → calibrated hand stream")
    p.add_argument("--hand", default="right", choices=("right", "left"))
    p.add_argument("--seed", type=int, default=7, help="simulated subject")
    p.add_argument("--stream", type=float, default=10.0, help="seconds of calibrated stream after the calibration")
    p.add_argument("--out", default="demo_output", help="folder for the outputs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.cli.health_view import health_table
    from fsglove_sdk.demo import run_demo

    console = Console()
    last_step = {"name": None, "msg": None}

    def on_progress(p) -> None:
        if p.step.name != last_step["name"] or (p.message != last_step["msg"] and p.state.value in ("done", "waiting")):
            console.print(f"  [cyan]{p.step.name:<13}[/cyan] {p.state.value:<10} {p.message}")
            last_step.update(name=p.step.name, msg=p.message)

    console.rule("fsglove demo")
    report = run_demo(Path(args.out), args.hand, args.seed, args.stream, on_progress, lambda m: console.print(f"[bold]▶ {m}[/bold]"))
    console.print(health_table(report.health, report.stats, title=f"IMU health ({report.hand.value} glove)"))

    cal = report.calibration
    res = cal.profile.residuals
    summary = Table(title="summary (simulated; accuracy against the simulator's ground truth)")
    summary.add_column("measure")
    summary.add_column("value", justify="right")
    s = report.stats
    inj = report.injected
    stale = 100.0 * s.stale.sum() / max(s.frames * 16, 1)
    rows = [
        ("glove frames emitted / ticks written", f"{s.frames} / {report.ticks}"),
        ("IMU samples sent / dropped / corrupted", f"{inj.get('sent', 0)} / {inj.get('dropped', 0)} / {inj.get('corrupted', 0)}"),
        ("CRC errors found / corruptions injected", f"{report.crc_errors} / {inj.get('corrupted', 0)}"),
        ("stale IMU slots", f"{stale:.2f} %"),
        ("calibration compute", f"{cal.compute_ms:.0f} ms"),
        ("IMU heading spread (magnetometer disagreement)", f"{res['heading_spread_deg']:.1f}°"),
        ("worst reference-hold residual", f"{max(max(v) for v in res['hold_residual_deg'].values()):.2f}°"),
        ("β estimated (first 3) / true", f"{np.round(cal.profile.betas[:3], 2)} / {np.round(report.true_betas[:3], 2)}"),
    ]
    if len(report.joint_error_deg):
        e = report.joint_error_deg
        t = report.fingertip_error_mm
        rows += [
            ("joint-angle error mean / p95", f"{e.mean():.2f}° / {np.percentile(e, 95):.2f}°"),
            ("wrist-relative fingertip error mean / p95", f"{t.mean():.1f} mm / {np.percentile(t, 95):.1f} mm"),
            ("calibrated frames compared", str(len(e))),
        ]
    for name, value in rows:
        summary.add_row(name, value)
    console.print(summary)
    console.print(f"outputs in [bold]{Path(args.out).resolve()}[/bold] (profile: {report.profile_path.name})")
    return 0
