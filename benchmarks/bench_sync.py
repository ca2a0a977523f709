"""Throughput of ImuSynchronizer.push on 16 jittered IMU streams (pure Python, one core).

Prints samples/s and frames/s for a clean stream and one with 1 % of samples lost.
"""

from __future__ import annotations

import time

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, ImuSample
from fsglove_sdk.sync import ImuSynchronizer

RATE_HZ = 100
PERIOD_NS = 10_000_000
N_FRAMES = 6000


def make_stream(loss: float, seed: int = 0) -> list[ImuSample]:
    rng = np.random.default_rng(seed)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    samples = []
    for n in range(N_FRAMES):
        jitter = rng.integers(-1_500_000, 1_500_000, NUM_IMUS)
        lost = rng.random(NUM_IMUS) < loss
        for k in np.argsort(jitter):
            if lost[k]:
                continue
            samples.append(
                ImuSample(
                    imu=int(k),
                    device_time_ns=n * PERIOD_NS,
                    host_time_ns=1_000_000_000 + n * PERIOD_NS + int(jitter[k]),
                    seq=n,
                    quat=quat,
                )
            )
    return samples


def bench(samples: list[ImuSample]) -> tuple[float, float, int]:
    best = float("inf")
    frames = 0
    for _ in range(3):
        sync = ImuSynchronizer(RATE_HZ, 4_000_000, 200_000_000, latency_ns=2_000_000)
        push = sync.push
        t = time.perf_counter()
        for s in samples:
            push(s)
        sync.flush(samples[-1].host_time_ns + 10_000_000)
        best = min(best, time.perf_counter() - t)
        frames = sync.frames_emitted
    return len(samples) / best, frames / best, sync.stale_imu_slots


def main() -> None:
    print(f"{'stream':<12} {'samples':>8} {'samples/s':>12} {'frames/s':>10} {'stale slots':>12}")
    for name, loss in (("clean", 0.0), ("1% lost", 0.01)):
        samples = make_stream(loss)
        sps, fps, stale = bench(samples)
        print(f"{name:<12} {len(samples):>8} {sps:>12,.0f} {fps:>10,.0f} {stale:>12}")


if __name__ == "__main__":
    main()
