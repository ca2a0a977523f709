"""The live pipeline under load: two simulated gloves end to end, with and without a busy process.

Each run is ``fsglove demo``'s pipeline: per hand, a simulated glove writing 16 ptys from its
own process → ``fsglove serve`` (its own process) → the gRPC client in the hand's own process
→ calibration → the live pipeline (tracker alignment, HandTracker with online refinement,
LEAP retargeting with mink, MCAP + BVH + OpenVR exports, scoring) for ``--stream`` seconds.
The same runs once on the machine as it is and once beside a busy process
(``python -c 'while True: pass'``).

A second part measures a client that reads at half the glove's rate through ``fsglove serve``:
the age of the newest frame it gets after ``--slow-client-s`` seconds and the drops it is told of.

Figures: frames written / streamed / compared, flow-control gaps, too-old skips, time
reversals, serial arrival → calibrated hand frame p50/p99 (and → pipeline input, → retargeted),
CPU per stage and frame.
``--json PATH`` writes them (keys ``latency_p99_ms``, ``compared_fraction``,
``delivered_fraction``, ``time_reversals`` per condition and hand, and ``slow_client``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fsglove_sdk.demo import DemoError


def live_run(stream_s: float, seed: int) -> dict[str, dict[str, float]]:
    from fsglove_sdk.demo import run_demo

    with tempfile.TemporaryDirectory() as out:
        report = run_demo(Path(out), seed=seed, stream_s=stream_s)
    figures = {}
    for hand, summary in report.summary().items():
        h = report.hands[hand]
        # The demo's own summary, plus the figures under the names this benchmark reports.
        figures[hand] = {
            **summary,
            "frames_compared": h.frames_compared,
            "delivered_fraction": h.frames_streamed / max(1, h.stream_ticks),
            "latency_p50_ms": h.e2e_latency_ms[0],
            "latency_p99_ms": h.e2e_latency_ms[1],
            "too_old": h.too_old,
            **{f"cpu_{stage}_ms": ms for stage, ms in h.stage_cpu_ms.items()},
        }
    return figures


def slow_client(duration_s: float) -> dict[str, float]:
    """A consumer taking one frame per 20 ms from a 100 Hz simulated glove behind ``fsglove serve``."""
    from fsglove_sdk.sim.source import SimulatedGloveSource
    from fsglove_sdk.transport.client_source import GrpcGloveSource
    from fsglove_sdk.transport.server import GloveServer

    source = SimulatedGloveSource(hand="right", seed=3, duration_s=duration_s + 10.0)
    server = GloveServer(source, "127.0.0.1:0").start()
    try:
        with GrpcGloveSource(f"127.0.0.1:{server.port}") as client:
            ages, start = [], time.monotonic()
            for frame in client.frames():
                ages.append((time.monotonic_ns() - frame.frame_time_ns) / 1e6)
                time.sleep(0.02)
                if time.monotonic() - start > duration_s:
                    break
            counters = client.counters
            return {
                "duration_s": duration_s,
                "frames_taken": len(ages),
                "newest_age_ms": ages[-1],
                "age_p99_last_second_ms": float(np.percentile(ages[-50:], 99)),
                "server_dropped": counters.server_dropped,
                "gap_events": len(client.gaps),
            }
    finally:
        server.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stream", type=float, default=30.0, help="seconds of live stream per run")
    parser.add_argument("--slow-client-s", type=float, default=60.0, help="length of the half-rate client run, s")
    parser.add_argument("--conditions", default="idle,busy", help="idle, busy, both, or \"\" for the half-rate client only")
    parser.add_argument("--seed", type=int, default=7, help="first simulated subject (as fsglove demo)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()

    results: dict[str, object] = {}
    for condition in filter(None, args.conditions.split(",")):
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if condition == "busy" else None
        try:
            results[condition] = live_run(args.stream, seed=args.seed)
        except DemoError as exc:  # a run that failed is a result too: say why, go on with the next
            results[condition] = {"error": str(exc)}
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    print(f"live pipeline, two hands, {args.stream:g} s stream (this machine: {_cores()} cores)")
    header = ("condition", "hand", "streamed", "compared", "gaps", "too old", "reversals", "→hand p50/p99 ms",
              "→input p99 ms", "→retargeted p99 ms", "CPU hand/retarget ms")  # fmt: skip
    print(" | ".join(header))
    for condition, hands in results.items():
        if "error" in hands:
            print(f"{condition} | failed: {hands['error']}")
            continue
        for hand, f in hands.items():
            print(" | ".join([
                condition, hand, f"{f['frames_streamed']} ({100 * f['delivered_fraction']:.0f}%)",
                f"{f['frames_compared']} ({100 * f['compared_fraction']:.1f}%)", str(f["stream_gap_frames"]), str(f["too_old"]),
                str(f["time_reversals"]), f"{f['latency_p50_ms']:.1f} / {f['latency_p99_ms']:.1f}",
                f"{f['input_latency_p99_ms']:.1f}", f"{f['retargeted_latency_p99_ms']:.1f}",
                f"{f.get('cpu_hand_ms', float('nan')):.2f} / {f.get('cpu_retarget_ms', float('nan')):.2f}",
            ]))  # fmt: skip
    if args.slow_client_s > 0:
        results["slow_client"] = s = slow_client(args.slow_client_s)
        print(f"half-rate client after {s['duration_s']:g} s: newest frame {s['newest_age_ms']:.0f} ms old "
              f"(p99 over its last second {s['age_p99_last_second_ms']:.0f} ms), {s['server_dropped']} frames dropped "
              f"by the server, {s['gap_events']} gap events reported")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    sys.exit(main())
