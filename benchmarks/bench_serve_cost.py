"""Cost of the glove server's path: serial bytes in → serialized fsglove.v1 frame out, one glove of 16 IMUs.

Two measurements (DESIGN §10: ≤ 0.65 M instructions per 10-ms tick, ≤ 60 MB RSS, ≤ 8 threads):

* **Instructions per tick** under valgrind callgrind (deterministic, independent of
  machine load). The path runs in one thread over pre-encoded 0x91 frames, one read
  per port per tick as at 100 Hz: the reader's decode and sample step, the
  synchronizer and the packed wire encoding, each between markers (a call to
  ``getppid`` that callgrind dumps its counters before), then the whole chain as the
  server runs it. Needs valgrind (``apt-get install -y valgrind``; ``make bench``
  says so when it is missing); without it this part is skipped.
* **Live**: ``fsglove serve --config`` reading 16 ptys written at 100 Hz by a
  separate process, one gRPC client (``GrpcGloveSource``) in this process. The
  server process's CPU-s per second of stream (``/proc/PID/stat``), its RSS and
  thread count, and serial-write → client latency of complete frames.

``--json PATH`` writes ``instructions_per_tick``, ``cpu_s_per_s``, ``rss_mb``,
``threads`` and the rest of the figures.
"""

from __future__ import annotations

import argparse
import glob
import json
import multiprocessing as mp
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS
from fsglove_sdk.protocol.hi229 import encode_imusol

RATE_HZ = 100
PERIOD_NS = 1_000_000_000 // RATE_HZ
ROOT = Path(__file__).resolve().parent.parent


def make_ticks(n_ticks: int, seed: int = 0) -> list[list[bytes]]:
    """``n_ticks`` × 16 encoded 0x91 frames with moving, realistic values (IMU k on port k)."""
    rng = np.random.default_rng(seed)
    out = []
    for n in range(n_ticks):
        row = []
        for k in range(NUM_IMUS):
            q = rng.normal(size=4)
            row.append(encode_imusol(k, 5 + 10 * n + k, q / np.linalg.norm(q), rng.normal(size=3),
                                     10 * rng.normal(size=3), 40 * rng.normal(size=3)))  # fmt: skip
        out.append(row)
    return out


# --- callgrind --------------------------------------------------------------


def _callgrind_child(warmup: int, ticks: int) -> None:
    """The serve path in one thread; phases separated by ``os.getppid()`` markers."""
    from fsglove_sdk.driver.config import GloveConfig, PortConfig
    from fsglove_sdk.driver.serial_reader import SerialGloveReader
    from fsglove_sdk.protocol.hi229 import Hi229Decoder
    from fsglove_sdk.sync import ImuSynchronizer
    from fsglove_sdk.transport.convert import packed_frame_bytes

    frames_in = make_ticks(warmup + ticks)
    config = GloveConfig(glove_id="bench", hand="right", rate_hz=RATE_HZ, baud=115200, mode="9axis",
                         ports=tuple(PortConfig(url=f"bench://{k}", imu=k) for k in range(NUM_IMUS)))  # fmt: skip
    t0 = 10**12

    def host(n: int, k: int) -> int:
        return t0 + n * PERIOD_NS + 200_000 + k * 30_000

    def chain(lo: int, hi: int, sync: ImuSynchronizer, reader: SerialGloveReader, out: list) -> None:
        """Bytes → reader → synchronizer → wire bytes, as the server's reader and pump threads run it."""
        ports = reader._ports  # noqa: SLF001 - the reader's per-port step, without its I/O
        feed = reader._feed  # noqa: SLF001
        for n in range(lo, hi):
            row = frames_in[n]
            for k in range(NUM_IMUS):
                feed(ports[k], row[k], host(n, k))
            for f in pending + sync.flush_packed(host(n, 15) + 100_000):
                out.append(packed_frame_bytes(f))
            pending.clear()

    pending: list = []
    sync = ImuSynchronizer(RATE_HZ, 4_000_000, 200_000_000, "right", "bench", latency_ns=2_000_000)
    reader = SerialGloveReader(config, on_item=lambda *a: pending.extend(sync.push_item(*a)))
    out: list[bytes] = []
    chain(0, warmup, sync, reader, out)

    # Components, each over the same ticks with its own state.
    items: list[tuple] = []
    comp_reader = SerialGloveReader(config, on_item=lambda *a: items.append(a))
    decoders = [Hi229Decoder() for _ in range(NUM_IMUS)]
    comp_sync = ImuSynchronizer(RATE_HZ, 4_000_000, 200_000_000, "right", "bench", latency_ns=2_000_000)
    span = range(warmup, warmup + ticks)
    os.getppid()
    for n in span:
        for k in range(NUM_IMUS):
            decoders[k].feed_items(frames_in[n][k])
    os.getppid()
    ports = comp_reader._ports  # noqa: SLF001
    for n in span:
        for k in range(NUM_IMUS):
            comp_reader._feed(ports[k], frames_in[n][k], host(n, k))  # noqa: SLF001
    os.getppid()
    closed = []
    for i, a in enumerate(items):
        closed += comp_sync.push_item(*a)
        if i % NUM_IMUS == NUM_IMUS - 1:
            closed += comp_sync.flush_packed(a[2] + 100_000)
    os.getppid()
    wire = [packed_frame_bytes(f) for f in closed]
    os.getppid()
    chain(warmup, warmup + ticks, sync, reader, out)
    os.getppid()
    print("BENCH " + json.dumps({"frames": len(closed), "chain_frames": len(out), "bytes": len(wire[-1])}), file=sys.stderr)


def callgrind(ticks: int, warmup: int = 50) -> dict | None:
    """Instructions per tick by component, or ``None`` without valgrind."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return None
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "cg.out")
        cmd = [valgrind, "--tool=callgrind", "--dump-before=getppid", f"--callgrind-out-file={out}",
               sys.executable, __file__, "--_callgrind-child", str(warmup), str(ticks)]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"callgrind run failed ({proc.returncode}): {proc.stderr[-2000:]}")
        counts = {}
        for path in glob.glob(out + ".*"):
            with open(path, encoding="utf-8", errors="replace") as fh:
                match = re.search(r"^summary:\s*(\d+)", fh.read(), re.M)
            counts[int(path.rsplit(".", 1)[1])] = int(match.group(1)) if match else 0
        child = json.loads(next(line[6:] for line in proc.stderr.splitlines() if line.startswith("BENCH ")))
    # Part 1 is the set-up; parts 2..6 are the phases in the order the child ran them.
    names = ["decode", "reader (decode + sample)", "sync", "encode (packed)", "chain"]
    per_tick = {name: counts.get(i + 2, 0) / ticks for i, name in enumerate(names)}
    if child["frames"] != ticks or child["chain_frames"] < ticks:
        raise RuntimeError(f"expected {ticks} frames, the path made {child}")
    return {
        "ticks": ticks,
        "decode": per_tick["decode"],
        "samples": per_tick["reader (decode + sample)"] - per_tick["decode"],
        "sync": per_tick["sync"],
        "encode": per_tick["encode (packed)"],
        "components_total": per_tick["reader (decode + sample)"] + per_tick["sync"] + per_tick["encode (packed)"],
        "chain": per_tick["chain"],
        "wire_bytes_per_frame": child["bytes"],
    }


# --- live -------------------------------------------------------------------


def _write_ticks(master_fds: list[int], start: float, frames: list[list[bytes]], written) -> None:
    """Device side (its own process): tick ``n`` of every IMU at ``start + n / rate``; notes each write time.

    ``frames`` are encoded before the process starts: encoding on the way would make it late.
    """
    for n in range(len(frames)):
        delay = start + n / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        written[n] = time.monotonic_ns()
        for fd, frame in zip(master_fds, frames[n]):
            os.write(fd, frame)


def _proc_stats(pid: int) -> tuple[float, float, int]:
    """(CPU s, RSS MB, threads) of process ``pid``."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    status = dict(line.split(":", 1) for line in open(f"/proc/{pid}/status") if ":" in line)
    return cpu, int(status["VmRSS"].split()[0]) / 1024, int(status["Threads"])


def live(seconds: float) -> dict:
    """``fsglove serve`` over 16 ptys at 100 Hz with one client; the server process's costs."""
    sys.path.insert(0, str(ROOT / "tests"))
    from ptys import PtyPair

    from fsglove_sdk.transport.client_source import GrpcGloveSource

    ptys = [PtyPair() for _ in range(NUM_IMUS)]
    folder = tempfile.mkdtemp(prefix="fsglove-bench-")
    cfg = os.path.join(folder, "glove.toml")
    with open(cfg, "w") as fh:
        fh.write('[glove]\nid = "bench"\nhand = "right"\nrate_hz = 100\nbaud = 115200\nmode = "9axis"\n\n')
        for k, p in enumerate(ptys):
            fh.write(f'[[ports]]\nurl = "{p.path}"\nimu = {k}\n\n')
    warm_s = 2.0
    n_ticks = int((warm_s + seconds + 1.0) * RATE_HZ)
    ticks = make_ticks(n_ticks, seed=1)
    server = subprocess.Popen([sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--config", cfg, "--bind", "127.0.0.1:0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    source = None
    writer = None
    try:
        line = server.stdout.readline()
        match = re.search(r"on [^ ]+:(\d+)", line)
        if match is None:
            raise RuntimeError(f"fsglove serve did not start: {line!r} {server.stderr.read()[-2000:]}")
        written = mp.get_context("fork").Array("q", n_ticks, lock=False)
        start = time.monotonic() + 0.5
        writer = mp.get_context("fork").Process(target=_write_ticks, args=([p.master_fd for p in ptys], start, ticks, written))
        writer.start()
        source = GrpcGloveSource(f"127.0.0.1:{match.group(1)}")
        latencies: list[int] = []
        frames = complete = 0
        seqs: list[int] = []
        t_begin = start + warm_s
        measuring = False
        c0 = t0 = 0.0
        for frame in source.frames():
            now = time.monotonic()
            if not measuring and now >= t_begin:
                c0, _, _ = _proc_stats(server.pid)
                t0 = now
                measuring = True
            if measuring:
                frames += 1
                seqs.append(frame.seq)
                if frame.fresh.all():
                    complete += 1
                    tick = int(round((frame.samples[0].device_time_ns / 1e6 - 5) / 10))
                    if 0 <= tick < n_ticks and written[tick]:
                        latencies.append(time.monotonic_ns() - written[tick])
                if now - t0 >= seconds:
                    break
        c1, rss, threads = _proc_stats(server.pid)
        wall = time.monotonic() - t0
        missing = (seqs[-1] - seqs[0] + 1 - len(seqs)) if seqs else 0
    finally:
        if source is not None:
            source.close()
        if writer is not None:
            writer.join(10)
        server.terminate()
        server.wait(10)
        for p in ptys:
            p.close()
        shutil.rmtree(folder, ignore_errors=True)
    lat = np.array(latencies) / 1e6 if latencies else np.array([np.nan])
    return {
        "cpu_s_per_s": (c1 - c0) / wall,
        "rss_mb": rss,
        "threads": threads,
        "frames": frames,
        "complete": complete,
        "seq_missing": missing,
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "seconds": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=300, help="ticks counted under callgrind")
    parser.add_argument("--seconds", type=float, default=10.0, help="live stream measured, s")
    parser.add_argument("--no-live", action="store_true")
    parser.add_argument("--no-callgrind", action="store_true")
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--_callgrind-child", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._callgrind_child:
        _callgrind_child(*args._callgrind_child)
        return
    result: dict = {}
    if not args.no_callgrind:
        cg = callgrind(args.ticks)
        if cg is None:
            print("valgrind not installed (apt-get install -y valgrind): instruction counts skipped")
        else:
            result["callgrind"] = cg
            result["instructions_per_tick"] = cg["chain"]
            print(f"callgrind, {cg['ticks']} ticks of 16 IMUs (instructions per 10-ms tick, M)")
            for name in ("decode", "samples", "sync", "encode", "components_total", "chain"):
                print(f"  {name:<18} {cg[name] / 1e6:>7.3f}")
            print(f"  wire bytes/frame   {cg['wire_bytes_per_frame']:>7d}")
    if not args.no_live:
        lv = live(args.seconds)
        result["live"] = lv
        result.update(cpu_s_per_s=lv["cpu_s_per_s"], rss_mb=lv["rss_mb"], threads=lv["threads"])
        print(f"live: fsglove serve, 16 ptys x {RATE_HZ} Hz, one client, {lv['seconds']:.1f} s")
        print(f"  CPU-s/s {lv['cpu_s_per_s']:.3f}  RSS {lv['rss_mb']:.1f} MB  threads {lv['threads']}")
        print(f"  frames {lv['frames']} (complete {lv['complete']}, seq holes {lv['seq_missing']})  "
              f"latency p50 {lv['latency_p50_ms']:.2f} ms p99 {lv['latency_p99_ms']:.2f} ms")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
