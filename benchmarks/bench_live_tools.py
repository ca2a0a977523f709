"""Live senders in the live pipeline: Foxglove WebSocket (to one protocol client) and VMC (OSC/UDP).

Simulated glove frames (the simulator's IMU readings, ``simdata``) are paced at 100 Hz in
real time and restamped with the current clock, then run through ``Pipeline([HandStage],
[sink])`` with ``max_age_s=0.1`` as ``fsglove stream`` does. A timing wrapper around each
sink records when the pipeline finished a frame and the sink's CPU time per frame (its own
thread's). For Foxglove one ``websockets`` client subscribed to the transforms and the scene
records when each message arrives:

- ``*_rate_hz``: frames (messages) per second the sink sent / the client received;
- ``foxglove_mesh_rate_hz``: scene messages carrying the mesh, per second, at the client;
- ``foxglove_added_latency_ms_p50/p99``: stages done → message decoded by the client (the
  sink's queue, its work, the SDK server and the socket);
- ``*_cpu_ms_per_frame``: the sink's own CPU time per frame;
- ``hand_stage_ms_per_frame``: the hand stage's CPU per frame in the same run (the baseline
  the senders add to);
- ``ros2_export_frames_per_s``: offline ROS 2 export (TF and 16 IMU messages a frame), CPU
  time, beside the fsglove MCAP exporter on the same frames (mesh off) as a baseline.

The machine is shared: the load average is printed with the figures.

    .venv/bin/python benchmarks/bench_live_tools.py [--seconds 10] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import threading
import time
from dataclasses import replace

import numpy as np


def paced_frames(frames, rate_hz: float, seconds: float):
    """``frames`` cycled for ``seconds`` at ``rate_hz``, each restamped with the clock at its due time."""
    period_ns = round(1e9 / rate_hz)
    start = time.monotonic_ns()
    n = round(seconds * rate_hz)
    for i in range(n):
        due = start + i * period_ns
        wait = (due - time.monotonic_ns()) / 1e9
        if wait > 0:
            time.sleep(wait)
        now = time.monotonic_ns()
        f = frames[i % len(frames)]
        yield replace(f, frame_time_ns=now, seq=i, samples=[replace(s, host_time_ns=now) for s in f.samples])


class TimedSink:
    """Wraps a sink: per frame time, when the stages finished it; the sink's CPU per write."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self.name = type(sink).__name__
        self.done_ns: dict[int, int] = {}
        self.cpu_ns: list[int] = []

    def write(self, item) -> None:
        self.done_ns[item.glove.frame_time_ns] = item.done_ns
        c0 = time.thread_time_ns()
        self.sink.write(item)
        self.cpu_ns.append(time.thread_time_ns() - c0)

    def close(self) -> None:
        self.sink.close()


def foxglove_client(url: str, topics: list[str], conn, stop) -> None:
    """In a process of its own (as the Foxglove app is): subscribe to ``topics``, then send back
    ``(topic, log_time, receive ns, has_mesh)`` per message once ``stop`` is set."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    received = []
    with connect(url, subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"], max_size=None) as ws:
        channels: dict[str, int] = {}
        while not set(topics) <= set(channels):
            msg = json.loads(ws.recv(timeout=10))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": channels[t]} for i, t in enumerate(topics)]}))
        conn.send("ready")
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the pipeline closed its sinks: the server stopped
                break
            if isinstance(msg, bytes) and msg[0] == 1:
                now = time.monotonic_ns()
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                topic = topics[sub - 1]
                has_mesh = topic.endswith("scene") and b'"triangles":[{' in msg
                received.append((topic, log_time, now, has_mesh))
    conn.send(received)


def run_foxglove(frames, hand_stage_factory, seconds: float) -> dict[str, float]:
    from fsglove_sdk.pipeline import LiveFrame, Pipeline

    from fsglove_exporters.foxglove_live import FoxgloveLiveSink

    sink = FoxgloveLiveSink("127.0.0.1:0", {"mesh_rate_hz": 10})
    stage = hand_stage_factory()
    # One frame first so the channels are advertised before the client subscribes.
    first = next(paced_frames(frames, 100.0, 0.01))
    sink.write(stage.step(LiveFrame(first, first.frame_time_ns)))
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    topics = ["/hand/right/tf", "/hand/right/scene"]
    conn, child = ctx.Pipe()
    stop = ctx.Event()
    client = ctx.Process(target=foxglove_client, args=(sink.url, topics, child, stop), daemon=True)
    client.start()
    if not conn.poll(30) or conn.recv() != "ready":
        raise RuntimeError("the Foxglove client did not subscribe")
    time.sleep(0.3)
    timed = TimedSink(sink)
    report = Pipeline([stage], [timed], max_age_s=0.1).run(paced_frames(frames, 100.0, seconds))
    time.sleep(0.5)
    stop.set()
    received = conn.recv() if conn.poll(30) else []
    client.join(5)
    tf = [(t, r) for topic, t, r, _ in received if topic == topics[0] and t in timed.done_ns]
    meshes = [t for topic, t, _, m in received if topic == topics[1] and m]
    added = np.array([r - timed.done_ns[t] for t, r in tf]) / 1e6
    span = (tf[-1][1] - tf[0][1]) / 1e9 if len(tf) > 1 else float("nan")
    return {
        "foxglove_frames_sent": len(timed.cpu_ns),
        "foxglove_frames_received": len(tf),
        "foxglove_rate_hz": (len(tf) - 1) / span,
        "foxglove_mesh_rate_hz": (len(meshes) - 1) / ((meshes[-1] - meshes[0]) / 1e9) if len(meshes) > 1 else float("nan"),
        "foxglove_added_latency_ms_p50": float(np.percentile(added, 50)),
        "foxglove_added_latency_ms_p99": float(np.percentile(added, 99)),
        "foxglove_cpu_ms_per_frame": float(np.mean(timed.cpu_ns)) / 1e6,
        "foxglove_too_old": report.too_old,
        "foxglove_sink_dropped": sum(report.sink_dropped.values()),
        "hand_stage_ms_per_frame": report.stages[0].cpu_ns / max(report.stages[0].items, 1) / 1e6,
    }


def run_vmc(frames, hand_stage_factory, seconds: float) -> dict[str, float]:
    import socket

    from fsglove_sdk.pipeline import Pipeline

    from fsglove_exporters.vmc import VmcSender

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    got: list[int] = []
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            try:
                rx.recv(65536)
            except TimeoutError:
                continue
            got.append(time.monotonic_ns())

    thread = threading.Thread(target=receive, daemon=True)
    thread.start()
    timed = TimedSink(VmcSender(f"127.0.0.1:{rx.getsockname()[1]}"))
    report = Pipeline([hand_stage_factory()], [timed], max_age_s=0.1).run(paced_frames(frames, 100.0, seconds))
    time.sleep(0.3)
    stop.set()
    thread.join(2)
    rx.close()
    span = (got[-1] - got[0]) / 1e9 if len(got) > 1 else float("nan")
    return {
        "vmc_frames_sent": len(timed.cpu_ns),
        "vmc_frames_received": len(got),
        "vmc_rate_hz": (len(got) - 1) / span,
        "vmc_cpu_ms_per_frame": float(np.mean(timed.cpu_ns)) / 1e6,
        "vmc_cpu_ms_per_frame_p99": float(np.percentile(timed.cpu_ns, 99)) / 1e6,
    }


def run_ros2_export(frames, hand_frames) -> dict[str, float]:
    """Offline ROS 2 export (TF, 16 IMU messages, per frame) against the fsglove MCAP exporter, same frames."""
    import tempfile

    from fsglove_exporters.mcap_writer import McapExporter
    from fsglove_exporters.ros2 import Ros2Exporter

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, cls in (("ros2", Ros2Exporter), ("mcap", McapExporter)):
            ex = cls(os.path.join(tmp, f"{key}.mcap"), {"mesh_rate_hz": 0} if key == "mcap" else {})
            ex.write(frames[0])
            ex.write(hand_frames[0])
            c0 = time.process_time()
            for glove, hand in zip(frames[1:], hand_frames[1:]):
                ex.write(glove)
                ex.write(hand)
            ex.close()
            out[f"{key}_export_frames_per_s"] = (len(frames) - 1) / (time.process_time() - c0)
    out["ros2_over_mcap_speed"] = out["ros2_export_frames_per_s"] / out["mcap_export_frames_per_s"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="streaming time per sender, s")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()

    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.pipeline import HandStage

    from fsglove_exporters.simdata import simulate_glove_frames

    sim = simulate_glove_frames("right", duration_s=4.0, seed=11)
    model = load_hand_model("right")

    def hand_stage():
        return HandStage(HandTracker(sim.profile, model))

    results = {"load_average_1min": os.getloadavg()[0]}
    results.update(run_foxglove(sim.frames, hand_stage, args.seconds))
    results.update(run_vmc(sim.frames, hand_stage, args.seconds))
    tracker = HandTracker(sim.profile, model)
    results.update(run_ros2_export(sim.frames, [tracker.process(f) for f in sim.frames]))
    targets = {
        "foxglove_rate_hz": (">=", 100.0 * 0.98), "foxglove_mesh_rate_hz": (">=", 10.0 * 0.98),
        "foxglove_added_latency_ms_p99": ("<=", 10.0), "vmc_rate_hz": (">=", 100.0 * 0.98),
        "vmc_cpu_ms_per_frame": ("<=", 2.0), "ros2_export_frames_per_s": (">=", 1000.0),
    }  # fmt: skip
    print(f"{'figure':38s} {'value':>10s}  target")
    for key, value in results.items():
        target = targets.get(key)
        mark = ""
        if target is not None:
            op, bound = target
            ok = value >= bound if op == ">=" else value <= bound
            mark = f"{op} {bound:g}  {'met' if ok else 'NOT MET'}"
        print(f"{key:38s} {value:10.3f}  {mark}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
