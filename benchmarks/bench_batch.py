"""Batch conversion throughput: 8 simulated 60-s two-hand recordings on 1 and then 2 workers.

Each of the 16 tasks (one hand of one recording) runs the hand stream, BVH and OpenVR JSON
exports and LEAP retargeting with its robot-side metrics. Prints wall time per worker count,
the throughput ratio, the per-task overhead (1-worker wall time less the tasks' own compute time,
per task: scheduling, result shipping, manifest writes) and each worker's peak RSS. The engine's
start (a local Ray cluster) is timed apart.

The machine is shared, so the wall-time ratio is only as good as the idle cores the run had: the
load average is printed beside it, and each task's CPU time over its wall time (``CPU/wall``:
under 1 when other work took the cores). The load-independent figures are CPU seconds: every
process of the batch (driver, the engine's own processes, workers) is read from ``/proc`` before
the engine closes, split into the tasks' own CPU time, the workers' setup (imports, models, planning) and
the rest (driver, Ray's daemons); ``idle-machine speedup`` is the ratio of the two runs' wall-time
lower bounds on ``--cores`` idle cores: max(longest worker's task CPU, all CPU / cores).

    .venv/bin/python benchmarks/bench_batch.py [--engine ray|local] [--seconds 60] [--recordings 8] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

FORMATS = ["bvh", "openvr"]
ROBOTS = ["leap_right", "leap_left"]
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def make_archive(folder: Path, seconds: float, recordings: int) -> list[Path]:
    """The simulated recordings (kept between runs in ``folder`` when their length matches)."""
    from batch_sim import write_sim_recording

    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "seconds.txt"
    paths = [folder / f"bench{i}.mcap" for i in range(recordings)]
    for stale in set(folder.glob("bench*.mcap")) - set(paths):
        stale.unlink()
    if not (stamp.exists() and stamp.read_text() == str(seconds)):
        for p in paths:
            p.unlink(missing_ok=True)
    for i, p in enumerate(paths):
        if not p.exists():
            write_sim_recording(p, duration_s=seconds, seed=100 + i)
    stamp.write_text(str(seconds))
    return paths


def process_tree_cpu(root: int) -> dict[int, tuple[str, float]]:
    """``{pid: (command name, CPU s)}`` of every live descendant of ``root`` (Linux ``/proc``)."""
    parent: dict[int, int] = {}
    info: dict[int, tuple[str, float]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:  # ended meanwhile
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        parent[int(entry)] = int(fields[1])
        info[int(entry)] = (name, (int(fields[11]) + int(fields[12])) / CLOCK_TICKS)
    out = {}
    for pid in info:
        p = pid
        while p in parent and p != root:
            p = parent[p]
        if p == root and pid != root:
            out[pid] = info[pid]
    return out


def makespan(task_cpu_by_worker: dict[str, list[float]]) -> float:
    """The busiest worker's total task CPU, s."""
    return max(sum(v) for v in task_cpu_by_worker.values())


def run_once(engine_kind: str, workers: int, archive: Path) -> dict:
    from fsglove_sdk.batch import Manifest, make_engine, run_batch

    out = Path(tempfile.mkdtemp(prefix="fsglove-bench-batch-out-"))
    load_before = os.getloadavg()[0]
    driver_cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    engine = make_engine(engine_kind, workers)
    startup = time.perf_counter() - t0
    try:
        report = run_batch([str(archive)], out, FORMATS, ROBOTS, engine)
        tree = process_tree_cpu(os.getpid())
        driver_cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        tasks = Manifest(str(out)).tasks
    finally:
        engine.close()
        shutil.rmtree(out, ignore_errors=True)
    if report.failed:
        raise SystemExit(f"bench_batch: tasks failed: {report.failed}")
    by_worker: dict[int, list[float]] = {}
    for t in tasks.values():
        by_worker.setdefault(t["worker"]["pid"], []).append(float(t["cpu_seconds"]))
    task_cpu = sum(report.task_cpu_seconds)
    worker_cpu = sum(tree[pid][1] for pid in by_worker if pid in tree)
    rest_cpu = sum(c for pid, (_, c) in tree.items() if pid not in by_worker)
    driver_cpu = (driver_cpu1.ru_utime + driver_cpu1.ru_stime) - (driver_cpu0.ru_utime + driver_cpu0.ru_stime)
    work = sum(report.task_seconds) + sum(report.plan_seconds)
    n = len(report.task_seconds)
    recordings = len({t["input"] for t in tasks.values()})
    return {"workers": workers, "startup_s": startup, "wall_s": report.wall_s, "tasks": n, "recordings": recordings,
            "task_s_mean": sum(report.task_seconds) / n, "cpu_share": task_cpu / sum(report.task_seconds),
            "overhead_s": (report.wall_s - work) / n if workers == 1 else None,
            "peak_rss_mib": max(w["peak_rss_mib"] for w in report.workers.values()), "worker_processes": len(report.workers),
            "task_cpu_s": task_cpu, "worker_setup_cpu_s": worker_cpu - task_cpu,
            "driver_cpu_s": driver_cpu, "engine_cpu_s": rest_cpu, "busiest_worker_task_cpu_s": makespan(by_worker),
            "cpu_s_per_recording": (worker_cpu + rest_cpu + driver_cpu) / recordings,
            "engine_processes": sorted({name for pid, (name, _) in tree.items() if pid not in by_worker}),
            "load_before": load_before, "load_after": os.getloadavg()[0]}  # fmt: skip


def idle_wall_bound(row: dict, cores: int) -> float:
    """Least wall time this run's CPU work needs on ``cores`` idle cores, s."""
    all_cpu = row["cpu_s_per_recording"] * row["recordings"]
    return max(row["busiest_worker_task_cpu_s"], all_cpu / cores)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--engine", choices=("ray", "local"), default="ray")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each recording (default 60)")
    parser.add_argument("--recordings", type=int, default=8, help="recordings in the archive (default 8)")
    parser.add_argument("--cores", type=int, default=2, help="idle cores assumed by the idle-machine speedup (default 2)")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "fsglove-bench-batch", help="where the recordings are kept")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    t = time.perf_counter()
    make_archive(args.data, args.seconds, args.recordings)
    print(f"archive: {args.recordings} recordings × {args.seconds:g} s × 2 hands in {args.data} ({time.perf_counter() - t:.1f} s to make or find)")
    rows = [run_once(args.engine, n, args.data) for n in (1, 2)]
    one, two = rows
    speedup = one["wall_s"] / two["wall_s"]
    idle_speedup = idle_wall_bound(one, args.cores) / idle_wall_bound(two, args.cores)
    per_min = args.recordings / two["wall_s"] * 60.0
    print(f"engine {args.engine}, {os.cpu_count()} CPUs on this machine")
    print(f"{'workers':>7} {'start s':>8} {'wall s':>8} {'tasks':>5} {'task s':>7} {'overhead s':>10} {'CPU/wall':>8} {'peak RSS MiB/worker':>19} {'load 1-min':>11}")
    for r in rows:
        print(f"{r['workers']:>7} {r['startup_s']:>8.1f} {r['wall_s']:>8.1f} {r['tasks']:>5} {r['task_s_mean']:>7.2f} {'—' if r['overhead_s'] is None else format(r['overhead_s'], '.3f'):>10} {r['cpu_share']:>8.2f} "
              f"{r['peak_rss_mib']:>19.0f} {r['load_before']:>5.1f}→{r['load_after']:<5.1f}")  # fmt: skip
    print("CPU seconds (load-independent):")
    print(f"{'workers':>7} {'tasks':>8} {'worker setup':>12} {'driver':>7} {'engine procs':>12} {'per recording':>13} {'busiest worker':>14} {'idle wall bound':>15}")
    for r in rows:
        print(f"{r['workers']:>7} {r['task_cpu_s']:>8.1f} {r['worker_setup_cpu_s']:>12.1f} {r['driver_cpu_s']:>7.1f} {r['engine_cpu_s']:>12.1f} "
              f"{r['cpu_s_per_recording']:>13.1f} {r['busiest_worker_task_cpu_s']:>14.1f} {idle_wall_bound(r, args.cores):>15.1f}")  # fmt: skip
    print(f"engine processes: {', '.join(two['engine_processes']) or 'none'}")
    print(f"speedup 2 workers: {speedup:.2f}× wall (load {one['load_before']:.1f}–{two['load_after']:.1f}), {idle_speedup:.2f}× on {args.cores} idle cores "
          f"(from CPU time)  recordings/min (2 workers): {per_min:.2f}  overhead/task: {one['overhead_s']:.3f} s")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"recordings_per_min": per_min, "speedup_2_workers": speedup, "overhead_s": one["overhead_s"],
                                         "speedup_2_workers_idle_cores": idle_speedup, "cpu_s_per_recording": two["cpu_s_per_recording"],
                                         "engine": args.engine, "recording_s": args.seconds, "recordings": args.recordings,
                                         "rows": rows}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
