"""Memory of a running ``fsglove sim``: resident set size sampled over a long run.

Starts ``fsglove sim --duration D`` in a subprocess, reads its RSS from ``/proc`` every
``--every`` seconds and prints a table of RSS against time, plus the growth from the end of
the warm-up (``--warmup`` s) to the end. The glove streams in real time, so the run takes
``--duration`` seconds (default 600: the issue's 10 minutes).

``--json PATH`` writes ``rss_mib`` (per sample), ``growth_mib`` (warm-up end → last sample),
``growth_mib_per_hour`` (the same, extrapolated) and the run parameters.

Run: ``python benchmarks/bench_sim_memory.py [--duration 600] [--warmup 30] [--every 10]``
(quick: ``--duration 60 --warmup 15``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def rss_mib(pid: int) -> float:
    """Resident set size of ``pid``, MiB (Linux ``/proc``)."""
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def measure(duration_s: float, warmup_s: float, every_s: float, hand: str = "right") -> dict:
    """Run the simulator and sample its RSS; returns the samples and the growth after warm-up."""
    cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "sim", "--hand", hand, "--duration", str(duration_s)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    start = time.monotonic()
    samples: list[tuple[float, float]] = []
    try:
        while proc.poll() is None:
            t = time.monotonic() - start
            try:
                samples.append((t, rss_mib(proc.pid)))
            except (OSError, RuntimeError):
                break
            time.sleep(every_s)
    finally:
        if proc.poll() is None:
            proc.terminate()
        _, err = proc.communicate(timeout=30)
    if proc.returncode not in (0, None):
        raise RuntimeError(f"fsglove sim failed ({proc.returncode}): {err.decode(errors='replace')[-500:]}")
    after = [(t, r) for t, r in samples if t >= warmup_s]
    if len(after) < 2:
        raise RuntimeError(f"too few samples after the {warmup_s:g} s warm-up; run longer")
    (t0, r0), (t1, r1) = after[0], after[-1]
    growth = r1 - r0
    return {
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "rss_mib": [{"t_s": round(t, 1), "rss_mib": round(r, 2)} for t, r in samples],
        "growth_mib": round(growth, 2),
        "growth_mib_per_hour": round(growth * 3600.0 / max(t1 - t0, 1e-9), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds the simulator runs")
    parser.add_argument("--warmup", type=float, default=30.0, help="seconds before growth is counted")
    parser.add_argument("--every", type=float, default=10.0, help="sampling period, s")
    parser.add_argument("--json", type=str, default=None, help="write the results here")
    args = parser.parse_args()
    result = measure(args.duration, args.warmup, args.every)
    print(f"{'t (s)':>8} {'RSS (MiB)':>10}")
    for row in result["rss_mib"]:
        print(f"{row['t_s']:8.1f} {row['rss_mib']:10.2f}")
    print(f"growth after {args.warmup:g} s warm-up: {result['growth_mib']:+.2f} MiB "
          f"({result['growth_mib_per_hour']:+.1f} MiB/h)")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
