"""Batch conversion throughput: 8 simulated 60-s two-hand recordings on 1 and then 2 workers.

Each of the 16 tasks (one hand of one recording) runs the hand stream, BVH and OpenVR JSON
exports and LEAP retargeting with its robot-side metrics. Prints wall time per worker count,
the throughput ratio, the per-task overhead (1-worker wall time less the tasks' own compute time,
per task: scheduling, result shipping, manifest writes) and each worker's peak RSS. The engine's
start (a local Ray cluster) is timed apart. The machine's load average is printed beside the
figures, and each task's CPU time over its wall time (``CPU/wall``: under 1 when other work
took the cores): the ratio is only as good as the idle cores it had.

    .venv/bin/python benchmarks/bench_batch.py [--engine ray|local] [--seconds 60] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

RECORDINGS = 8
FORMATS = ["bvh", "openvr"]
ROBOTS = ["leap_right", "leap_left"]


def make_archive(folder: Path, seconds: float) -> list[Path]:
    """The simulated recordings (kept between runs in ``folder`` when their length matches)."""
    from batch_sim import write_sim_recording

    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "seconds.txt"
    paths = [folder / f"bench{i}.mcap" for i in range(RECORDINGS)]
    if stamp.exists() and stamp.read_text() == str(seconds) and all(p.exists() for p in paths):
        return paths
    for i, p in enumerate(paths):
        write_sim_recording(p, duration_s=seconds, seed=100 + i)
    stamp.write_text(str(seconds))
    return paths


def run_once(engine_kind: str, workers: int, archive: Path) -> dict:
    from fsglove_sdk.batch import make_engine, run_batch

    out = Path(tempfile.mkdtemp(prefix="fsglove-bench-batch-out-"))
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    engine = make_engine(engine_kind, workers)
    startup = time.perf_counter() - t0
    try:
        report = run_batch([str(archive)], out, FORMATS, ROBOTS, engine)
    finally:
        engine.close()
        shutil.rmtree(out, ignore_errors=True)
    if report.failed:
        raise SystemExit(f"bench_batch: tasks failed: {report.failed}")
    work = sum(report.task_seconds) + sum(report.plan_seconds)
    tasks = len(report.task_seconds)
    return {"workers": workers, "startup_s": startup, "wall_s": report.wall_s, "tasks": tasks, "task_s_mean": sum(report.task_seconds) / tasks,
            "cpu_share": sum(report.task_cpu_seconds) / sum(report.task_seconds),
            "overhead_s": (report.wall_s - work) / tasks if workers == 1 else float("nan"),
            "peak_rss_mib": max(w["peak_rss_mib"] for w in report.workers.values()), "worker_processes": len(report.workers),
            "load_before": load_before, "load_after": os.getloadavg()[0]}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engine", choices=("ray", "local"), default="ray")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each recording (default 60)")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "fsglove-bench-batch", help="where the recordings are kept")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t = time.perf_counter()
    make_archive(args.data, args.seconds)
    print(f"archive: {RECORDINGS} recordings × {args.seconds:g} s × 2 hands in {args.data} ({time.perf_counter() - t:.1f} s to make or find)")
    rows = [run_once(args.engine, n, args.data) for n in (1, 2)]
    one, two = rows
    speedup = one["wall_s"] / two["wall_s"]
    per_min = RECORDINGS / two["wall_s"] * 60.0
    print(f"engine {args.engine}, {os.cpu_count()} CPUs on this machine")
    print(f"{'workers':>7} {'start s':>8} {'wall s':>8} {'tasks':>5} {'task s':>7} {'overhead s':>10} {'CPU/wall':>8} {'peak RSS MiB/worker':>19} {'load 1-min':>11}")
    for r in rows:
        print(f"{r['workers']:>7} {r['startup_s']:>8.1f} {r['wall_s']:>8.1f} {r['tasks']:>5} {r['task_s_mean']:>7.2f} {r['overhead_s']:>10.3f} {r['cpu_share']:>8.2f} "
              f"{r['peak_rss_mib']:>19.0f} {r['load_before']:>5.1f}→{r['load_after']:<5.1f}")  # fmt: skip
    print(f"speedup 2 workers: {speedup:.2f}×  recordings/min (2 workers): {per_min:.2f}  overhead/task: {one['overhead_s']:.3f} s")
    if args.json:
        args.json.write_text(json.dumps({"recordings_per_min": per_min, "speedup_2_workers": speedup, "overhead_s": one["overhead_s"],
                                         "engine": args.engine, "recording_s": args.seconds, "rows": rows}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
