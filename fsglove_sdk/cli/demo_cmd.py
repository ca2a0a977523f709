"""``fsglove demo``: both simulated gloves end to end, with a summary against ground truth."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="simulated gloves → fsglove serve → client → calibration → calibrated stream → LEAP → exports"
    )
    p.add_argument("--seed", type=int, default=7, help="first simulated subject")
    p.add_argument("--stream", type=float, default=20.0, help="seconds of calibrated stream after the calibration")
    p.add_argument("--quick", action="store_true", help="short stream (3 s) for a fast check")
    p.add_argument("--hands", default="right,left", help="comma-separated hands to simulate: right, left or both")
    p.add_argument("--out", default="demo_output", help="folder for the outputs")
    p.set_defaults(func=run)


def summary_rows(report) -> list[tuple[str, ...]]:
    """The summary table: one row per measure, one column per hand."""
    import numpy as np

    def pct(a, q):
        return float(np.percentile(a, q)) if len(a) else float("nan")

    rows = []
    hands = list(report.hands.values())

    def row(name, fn):
        rows.append((name, *(fn(h) for h in hands)))

    row("glove ticks written / frames delivered", lambda h: f"{h.ticks} / {h.frames_received}")
    row("IMU samples dropped / corrupted (injected)", lambda h: f"{h.injected.get('dropped', 0)} / {h.injected.get('corrupted', 0)}")
    row("frames compared / streamed (scored against ground truth)", lambda h: f"{h.frames_compared} / {h.frames_streamed} ({100 * h.compared_fraction:.1f}%)")
    row("stream gaps / too old when taken (frames) / time reversals", lambda h: f"{h.stream_gap_frames} / {h.too_old} / {h.time_reversals}")
    row("serial arrival → client, p50 / p99", lambda h: f"{h.latency_ms[0]:.1f} / {h.latency_ms[1]:.1f} ms")
    row("serial arrival → calibrated hand frame, p50 / p99", lambda h: f"{h.e2e_latency_ms[0]:.1f} / {h.e2e_latency_ms[1]:.1f} ms")
    row("  … → live pipeline input / → retargeted, p99", lambda h: f"{h.input_latency_ms[1]:.1f} / {h.output_latency_ms[1]:.1f} ms")
    row("client clock-offset error (true offset 0)", lambda h: f"{h.clock_offset_error_ms:.2f} ms")
    row("calibration compute", lambda h: f"{h.calibration.compute_ms:.0f} ms")
    row("IMU heading spread found", lambda h: f"{h.calibration.profile.residuals['heading_spread_deg']:.1f}°")
    row("tracker time offset (confidence)", lambda h: f"{h.tracker_offset_ms[0]:+.1f} ms ({h.tracker_offset_ms[1]:.2f})")
    row("joint-angle error, fresh joints: mean / p95", lambda h: f"{h.fresh_joint_error_deg.mean():.2f}° / {pct(h.fresh_joint_error_deg, 95):.2f}°")
    row("  all joints p95 (share on a stale IMU)", lambda h: f"{pct(h.joint_error_deg, 95):.2f}° ({100 * (1 - h.joint_fresh.mean()):.1f}%)")
    row("fingertip error (wrist-relative) mean / p95", lambda h: f"{h.fingertip_error_mm.mean():.1f} / {pct(h.fingertip_error_mm, 95):.1f} mm")
    row("mesh error (hand frame) mean, frames with every joint fresh / all", lambda h: f"{h.fresh_mesh_error_mm.mean():.1f} / {h.mesh_error_mm.mean():.1f} mm")
    row("wrist position error median / p95", lambda h: f"{pct(h.wrist_error_mm, 50):.1f} / {pct(h.wrist_error_mm, 95):.1f} mm")
    row("held-out pinch distance (median per finger)", lambda h: " ".join(f"{v:.1f}" for v in h.pinch_mm.values()) + " mm")
    row("online refinement: largest correction", lambda h: f"{h.refinement_deg:.2f}°")
    row("LEAP pinch success / false closures (robot kinematics)", lambda h: f"{100 * h.robot.get('pinch_success', float('nan')):.0f}% / {100 * h.robot.get('false_close', float('nan')):.1f}%")
    row("LEAP aperture error / commanded penetration", lambda h: f"{h.robot.get('aperture_err_mm', float('nan')):.1f} / {h.robot.get('penetration_mm', float('nan')):.1f} mm")
    row("LEAP retarget p50 / p99", lambda h: f"{h.retarget_ms[0]:.2f} / {h.retarget_ms[1]:.2f} ms")
    row("β estimated (first 3) vs true", lambda h: f"{np.round(h.calibration.profile.betas[:3], 1)} vs {np.round(h.true_betas[:3], 1)}")
    return rows


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.demo import DemoError, run_demo

    stream = 3.0 if args.quick else args.stream
    hands = tuple(h.strip() for h in args.hands.split(",") if h.strip())
    if not stream > 0:
        raise CliError(f"--stream must be a positive number of seconds, got {args.stream:g}")
    if not hands or any(h not in ("right", "left") for h in hands) or len(set(hands)) != len(hands):
        raise CliError(f"--hands must be right, left or right,left; got {args.hands!r}")
    console = Console()
    start = time.monotonic()

    def on_event(kind: str, payload) -> None:
        stamp = f"[dim]{time.monotonic() - start:5.1f}s[/dim]"
        if kind == "stage":
            console.print(f"{stamp} [bold]▶[/bold] {payload}")
        elif kind == "progress":
            hand, progress = payload
            if progress.state.value == "done":
                console.print(f"{stamp}   {hand.value:<5} [green]✓[/green] {progress.step.name}")

    console.rule("fsglove demo — simulated gloves, no hardware, no MANO licence")
    try:
        report = run_demo(Path(args.out), seed=args.seed, stream_s=stream, hands=hands, on_event=on_event)
    except DemoError as exc:
        console.print(f"[bold red]fsglove demo failed:[/bold red] {exc}")
        return 1

    import json

    (report.out_dir / "summary.json").write_text(json.dumps({"hands": report.summary(), "timings_s": report.timings}, indent=2))
    table = Table(title="summary — simulated; accuracy against the simulator's ground truth")
    table.add_column("measure")
    for hand in report.hands:
        table.add_column(hand, justify="right")
    for row in summary_rows(report):
        table.add_row(*row)
    console.print(table)
    for stage, seconds in report.timings.items():
        console.print(f"  {stage}: {seconds:.1f} s")
    console.print(f"outputs in [bold]{report.out_dir.resolve()}[/bold]:")
    for path in sorted(report.out_dir.iterdir()):
        console.print(f"  {path.name}")
    failures = [f for h in report.hands.values() for f in h.failures()]
    for failure in failures:
        console.print(f"[bold red]fsglove demo failed:[/bold red] {failure}")
    return 1 if failures else 0
