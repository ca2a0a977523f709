"""CPU cost of the serial driver: 16 pty ports x 100 Hz into SerialGloveSource.

The device side (frame writers) runs in a separate process, so the CPU time
measured (getrusage of this process: port threads, synchronizer, consumer) is
the driver's alone. Budget (DESIGN §10): <= 0.1 CPU-s per second of stream.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS
from fsglove_sdk.driver.config import GloveConfig, PortConfig
from fsglove_sdk.driver.serial_reader import SerialGloveReader
from fsglove_sdk.driver.source import SerialGloveSource
from fsglove_sdk.protocol.hi229 import encode_imusol

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from ptys import PtyPair  # noqa: E402

RATE_HZ = 100
DURATION_S = 5.0


def write_frames(master_fds: list[int], start: float, duration_s: float) -> None:
    """Device side: every IMU writes one 0x91 frame per period on an absolute schedule."""
    import os

    n_ticks = int(duration_s * RATE_HZ)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    frames = [[encode_imusol(k, 10 * n, quat) for k in range(NUM_IMUS)] for n in range(n_ticks)]
    for n in range(n_ticks):
        delay = start + n / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for fd, frame in zip(master_fds, frames[n]):
            os.write(fd, frame)


def cpu_s() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def measure(kind: str) -> dict[str, float]:
    ptys = [PtyPair() for _ in range(NUM_IMUS)]
    config = GloveConfig(
        glove_id="bench",
        hand="right",
        rate_hz=RATE_HZ,
        baud=115200,
        mode="9axis",
        ports=tuple(PortConfig(url=p.path, imu=k) for k, p in enumerate(ptys)),
    )
    counted = {"samples": 0}
    frames: list = []
    if kind == "reader only":
        driver = SerialGloveReader(config, lambda s: counted.__setitem__("samples", counted["samples"] + 1))
        driver.start()
        consumer = None
    else:
        driver = SerialGloveSource(config)
        consumer = threading.Thread(target=lambda: frames.extend(driver.frames()), daemon=True)
        consumer.start()
    while not all(h.connected for h in driver.health()):
        time.sleep(0.01)
    start = time.monotonic() + 1.0
    writer = mp.get_context("fork").Process(target=write_frames, args=([p.master_fd for p in ptys], start, DURATION_S))
    writer.start()
    time.sleep(max(0.0, start - time.monotonic()))
    c0, t0 = cpu_s(), time.monotonic()
    writer.join()
    time.sleep(0.05)
    c1, t1 = cpu_s(), time.monotonic()
    health = driver.health()
    if kind == "reader only":
        driver.stop()
    else:
        driver.close()
        consumer.join()
    for p in ptys:
        p.close()
    samples = sum(h.frames for h in health)
    complete = sum(bool(f.fresh.all()) for f in frames)
    return {
        "cpu_per_s": (c1 - c0) / (t1 - t0),
        "samples": samples,
        "frames": len([f for f in frames if f.fresh.any()]),
        "complete": complete,
        "wall": t1 - t0,
    }


def main() -> None:
    print(f"16 ports x {RATE_HZ} Hz for {DURATION_S:.0f} s, writers in a child process")
    print(f"{'driver':<22} {'CPU-s/s':>8} {'samples':>8} {'frames':>7} {'complete':>9}")
    for kind in ("reader only", "reader + sync (source)"):
        r = measure(kind)
        frames = f"{r['frames']:>7}" if kind != "reader only" else f"{'-':>7}"
        complete = f"{r['complete']:>9}" if kind != "reader only" else f"{'-':>9}"
        print(f"{kind:<22} {r['cpu_per_s']:>8.3f} {r['samples']:>8} {frames} {complete}")


if __name__ == "__main__":
    main()
