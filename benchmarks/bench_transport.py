"""Transport budgets (DESIGN §10), over real ptys and loopback gRPC.

1. Latency, two gloves at 100 Hz: simulated gloves write HI229 frames to ptys in this
   process; one ``fsglove serve --config`` process per glove reads them (serial driver →
   sync → gRPC); a ``grpc://`` client source here receives the frames. Latency runs from the
   serial read of the earliest fresh sample of a frame (its host time, stamped by the driver
   as the bytes arrive) to the frame's arrival in the client, on the client clock.
2. Server cost at 16 IMUs × 100 Hz: CPU-seconds per second (utime+stime of the serve process)
   and resident memory, with one client streaming.

Targets: p99 ≤ 5 ms; ≤ 0.25 CPU-s/s; ≤ 80 MB RSS.

The simulated HI229s lose or corrupt ~1.2 % of their frames, so ~17 % of glove frames
lack an IMU. The synchronizer holds such a frame until the next complete frame or its
deadline (frame time + slop + latency, 14 ms with the default sync settings); those
frames are reported apart from the complete ones, whose latency is the transport's.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from fsglove_sdk.sim.glove import SimulatedGlove
from fsglove_sdk.transport.client_source import GrpcGloveSource

DURATION_S = 10.0
WARMUP_S = 2.0
TICKS = os.sysconf("SC_CLK_TCK")


def _serve(config: Path) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--config", str(config), "--bind", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line = proc.stdout.readline()
    if "serving" not in line:
        proc.kill()
        raise RuntimeError(f"fsglove serve did not start: {line!r}")
    return proc, int(line.split(" on ")[1].split()[0].rsplit(":", 1)[1])


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _drain(src: GrpcGloveSource, stop: threading.Event, out: list[tuple[int, bool]]) -> None:
    """Per frame taken from the client: (byte-in -> here latency ns, every IMU fresh)."""
    for frame in src.frames():
        if stop.is_set():
            break
        now = time.monotonic_ns()
        fresh = [s.host_time_ns for k, s in enumerate(frame.samples) if s is not None and frame.fresh[k]]
        if fresh:
            out.append((now - min(fresh), bool(frame.fresh.all())))


def _pct(values: list[int], q: float) -> float:
    return float(np.percentile(values, q)) / 1e6 if values else float("nan")


def run(n_gloves: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        gloves, procs, clients = [], [], []
        stop = threading.Event()
        try:
            for i in range(n_gloves):
                glove = SimulatedGlove(hand="right" if i == 0 else "left", seed=i + 1, rate_hz=100).open()
                gloves.append(glove)
                proc, port = _serve(glove.write_config(Path(tmp) / f"glove{i}.toml"))
                procs.append(proc)
                clients.append(GrpcGloveSource(f"127.0.0.1:{port}"))
            for c in clients:
                c.wait_connected(10.0)
            for g in gloves:
                g.start()
            taken: list[list[tuple[int, bool]]] = [[] for _ in clients]
            threads = [threading.Thread(target=_drain, args=(c, stop, t), daemon=True) for c, t in zip(clients, taken)]
            for t in threads:
                t.start()
            time.sleep(WARMUP_S)
            for c in clients:
                c.sample_latency.__init__()
                c.frame_latency.__init__()
            for t in taken:
                t.clear()
            cpu0 = [_cpu_s(p.pid) for p in procs]
            t0 = time.monotonic()
            time.sleep(DURATION_S)
            wall = time.monotonic() - t0
            cpu = [(_cpu_s(p.pid) - c0) / wall for p, c0 in zip(procs, cpu0)]
            rss = [_rss_mb(p.pid) for p in procs]
            lat = [c.sample_latency.summary() for c in clients]
            frames = sum(c.counters.frames for c in clients)
            missing = sum(c.counters.missing for c in clients)
            rows = [r for t in taken for r in t]
        finally:
            stop.set()
            for c in clients:
                c.close()
            for p in procs:
                p.terminate()
                p.wait(5)
            for g in gloves:
                g.stop()
    complete = [ns for ns, whole in rows if whole]
    held = [ns for ns, whole in rows if not whole]
    return {
        "complete_p50_ms": _pct(complete, 50),
        "complete_p99_ms": _pct(complete, 99),
        "held_p50_ms": _pct(held, 50),
        "held_p99_ms": _pct(held, 99),
        "held_fraction": len(held) / max(1, len(rows)),
        "p50_ms": max(x["p50_ms"] for x in lat),
        "p99_ms": max(x["p99_ms"] for x in lat),
        "max_ms": max(x["max_ms"] for x in lat),
        "cpu_s_per_s": max(cpu),
        "rss_mb": max(rss),
        "frames": frames,
        "missing": missing,
    }


def main() -> None:
    two = run(2)
    one = run(1)
    rows = [
        ("byte-in -> client frame p50, 2 gloves x 100 Hz", f"{two['p50_ms']:.2f} ms", "-"),
        ("byte-in -> client frame p99, 2 gloves x 100 Hz", f"{two['p99_ms']:.2f} ms", "<= 5 ms"),
        ("byte-in -> client frame max, 2 gloves x 100 Hz", f"{two['max_ms']:.2f} ms", "-"),
        ("  complete frames p50 / p99", f"{two['complete_p50_ms']:.2f} / {two['complete_p99_ms']:.2f} ms", "p99 <= 5 ms"),
        (
            f"  frames held for a lost IMU ({two['held_fraction']:.0%}) p50 / p99",
            f"{two['held_p50_ms']:.2f} / {two['held_p99_ms']:.2f} ms",
            "sync policy",
        ),
        ("frames received / missing (2 gloves)", f"{two['frames']} / {two['missing']}", "-"),
        ("server CPU, 16 IMUs x 100 Hz, 1 client", f"{one['cpu_s_per_s']:.3f} CPU-s/s", "<= 0.25"),
        ("server RSS, 16 IMUs x 100 Hz", f"{one['rss_mb']:.1f} MB", "<= 80 MB"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"{'measure':<{width}}  {'value':>18}  target")
    for name, value, target in rows:
        print(f"{name:<{width}}  {value:>18}  {target}")


if __name__ == "__main__":
    main()
