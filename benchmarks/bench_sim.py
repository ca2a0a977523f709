"""Simulator throughput: motion generation, IMU model and frame encoding, faster than real time."""

from __future__ import annotations

import tempfile
import time

import numpy as np

from fsglove_sdk.sim.glove import SimulatedGlove
from fsglove_sdk.sim.imu_model import PROFILES, ImuSimulator, draw_wearing
from fsglove_sdk.sim.motion import MotionSpec, generate_motion


def _best(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    seconds = 30.0
    rate = 100
    ticks = int(seconds * rate)
    spec = MotionSpec(duration_s=seconds, rate_hz=rate)
    motion = generate_motion(spec, np.random.default_rng(0))
    R = motion.link_rotations()
    profile = PROFILES["hi229"]
    wearing = draw_wearing(profile, np.random.default_rng(0))

    rows = [
        ("generate_motion", _best(lambda: generate_motion(spec, np.random.default_rng(0)))),
        ("link_rotations", _best(motion.link_rotations)),
        ("imu model (16 IMUs)", _best(lambda: ImuSimulator(wearing, profile, np.random.default_rng(1), rate).measure(R, motion.wrist_acceleration))),
    ]
    with tempfile.TemporaryDirectory() as d:
        rows.append(("render_to_files (all)", _best(lambda: SimulatedGlove(seed=0, duration_s=seconds).render_to_files(d), 1)))
    print(f"simulated {seconds:g} s at {rate} Hz ({ticks} ticks x 16 IMUs)")
    print(f"{'stage':<24}{'total s':>10}{'us/tick':>10}{'x realtime':>12}")
    for name, sec in rows:
        print(f"{name:<24}{sec:>10.3f}{sec / ticks * 1e6:>10.1f}{seconds / sec:>12.1f}")


if __name__ == "__main__":
    main()
