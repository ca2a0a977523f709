"""Tracker benchmarks: NatNet parsing, loopback NatNet and process IPC latency, offset-estimator accuracy.

Run: ``python benchmarks/bench_trackers.py``. Prints one plain table.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, ImuSample, RigidBodyPose
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_quat
from fsglove_sdk.sim import ImuSimulator, MotionSpec, draw_wearing, generate_motion, get_profile
from fsglove_sdk.tracking import dorsal_angular_speed, estimate_time_offset, tracker_angular_speed
from fsglove_trackers.middleware import ProcessTracker
from fsglove_trackers.natnet import NatNetTracker
from fsglove_trackers.natnet_protocol import MocapFrame, RigidBodySample, encode_frame, parse_frame, split_packet
from fsglove_trackers.natnet_server import NatNetServer
from fsglove_trackers.replay import write_poses


def bench_parse(n: int = 20000) -> float:
    bodies = [RigidBodySample(i, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0), 0.0, True) for i in range(4)]
    packet = encode_frame(MocapFrame(1, bodies, 1.0, 1, 2, 3, 0), (4, 1))
    t0 = time.perf_counter()
    for _ in range(n):
        parse_frame(split_packet(packet).payload, (4, 1))
    return (time.perf_counter() - t0) / n * 1e6


def bench_natnet_loopback(n: int = 2000) -> np.ndarray:
    server = NatNetServer({1: "hand"})
    client = NatNetTracker("127.0.0.1", server.address[1], local_ip="127.0.0.1")
    latencies = []
    it = client.poses()
    try:
        for k in range(n):
            sent = time.monotonic_ns()
            server.send_frame(MocapFrame(k + 1, [RigidBodySample(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, True)],
                                         0.0, sent, 0, 0, 0))  # fmt: skip
            pose = next(it)
            latencies.append(pose.host_time_ns - pose.tracker_time_ns)
    finally:
        client.close()
        server.close()
    return np.array(latencies)


def bench_ipc(rate_hz: float | None, n: int) -> tuple[np.ndarray, float, int, int]:
    """IPC latency samples, delivered rate and loss for ``n`` poses replayed in a child process."""
    with tempfile.TemporaryDirectory() as tmp:
        period = round(1e9 / (rate_hz or 1000.0))
        poses = [RigidBodyPose("hand", i * period, i * period, np.zeros(3), np.array([1.0, 0, 0, 0])) for i in range(n)]
        path = write_poses(Path(tmp) / "poses.jsonl", poses)
        tracker = ProcessTracker(f"replay:{path}" + (",realtime" if rate_hz else ""))
        t0 = time.perf_counter()
        got = sum(1 for _ in tracker.poses())
        elapsed = time.perf_counter() - t0
        tracker.close()
        return np.array(tracker.ipc_latency_ns), got / elapsed, n - got, tracker.gaps


def bench_estimator(seeds: list[int], injected_ms: float = 15.0) -> tuple[np.ndarray, np.ndarray, float]:
    errors, confidences, times = [], [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        motion = generate_motion(MotionSpec(duration_s=12.0, rate_hz=1000.0), rng)
        R = motion.link_rotations()
        profile = get_profile("hi229")
        readings = ImuSimulator(draw_wearing(profile, rng), profile, rng, 100.0).measure(R[::10], motion.wrist_acceleration[::10])
        fresh = np.zeros(NUM_IMUS, dtype=bool)
        fresh[0] = True
        frames = [GloveFrame(int(t), [ImuSample(0, int(t), int(t), k, readings.quat[k, 0], gyro=readings.gyro[k, 0])]
                             + [None] * (NUM_IMUS - 1), fresh, np.zeros(NUM_IMUS, dtype=np.int64))
                  for k, t in enumerate(motion.times_ns[::10])]  # fmt: skip
        idx = np.arange(0, len(motion), 4)
        noise = axis_angle_to_matrix(rng.normal(0, np.deg2rad(0.1) / np.sqrt(3), (len(idx), 3)))
        q = matrix_to_quat(noise @ R[idx, 0])
        poses = [RigidBodyPose("hand", int(motion.times_ns[i]) - round(injected_ms * 1e6), 0, np.zeros(3), qi)
                 for i, qi in zip(idx, q)]  # fmt: skip
        gt, gs = dorsal_angular_speed(frames)
        tt, ts = tracker_angular_speed(poses)
        t0 = time.perf_counter()
        est = estimate_time_offset(gt, gs, tt, ts)
        times.append(time.perf_counter() - t0)
        errors.append(est.offset_ns / 1e6 - injected_ms)
        confidences.append(est.confidence)
    return np.array(errors), np.array(confidences), float(np.mean(times))


def main() -> int:
    rows = [("NatNet 4.1 frame parse (4 bodies)", f"{bench_parse():.1f} µs/frame")]
    lat = bench_natnet_loopback()
    rows.append(("NatNet loopback send→pose (server→client thread)",
                 f"p50 {np.percentile(lat, 50) / 1e3:.0f} µs, p99 {np.percentile(lat, 99) / 1e3:.0f} µs"))  # fmt: skip
    for rate, n in ((240.0, 1200), (None, 20000)):
        ipc, delivered, lost, gaps = bench_ipc(rate, n)
        label = f"process IPC at {rate:.0f} Hz" if rate else "process IPC flat out"
        rows.append((label, f"p50 {np.percentile(ipc, 50) / 1e3:.0f} µs, p99 {np.percentile(ipc, 99) / 1e3:.0f} µs, "
                            f"{delivered:.0f} poses/s, lost {lost}, gaps {gaps}"))  # fmt: skip
    errors, confidence, seconds = bench_estimator(list(range(8)))
    rows.append(("offset estimator, 15 ms injected, 8 seeds",
                 f"|error| mean {np.mean(np.abs(errors)):.2f} ms, max {np.max(np.abs(errors)):.2f} ms, "
                 f"confidence min {confidence.min():.2f}, {seconds * 1e3:.0f} ms per estimate"))  # fmt: skip
    width = max(len(r[0]) for r in rows)
    print(f"{'benchmark':{width}s}  result")
    for name, value in rows:
        print(f"{name:{width}s}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
