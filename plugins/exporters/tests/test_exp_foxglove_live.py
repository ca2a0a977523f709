"""Foxglove live: the SDK's WebSocket server, read by an independent protocol client (``websockets``)."""

import subprocess
import sys
import time

import numpy as np
import pytest
from foxglove_client import FoxgloveClient, connect_when_served, free_port, world_point

from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.datamodel import ImuStatus
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.model_data import FINGERS, KP_TIPS
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.pipeline import HandStage, LiveFrame, Pipeline, RetargetStage
from fsglove_sdk.plugin_api import GROUP_RETARGETERS
from fsglove_sdk.registry import load

from fsglove_exporters.foxglove_live import FoxgloveLiveSink, parse_address

TOPICS = ["/hand/right/tf", "/hand/right/scene", "/glove/right/health"]


def _drain(client, topics, first_seq_time, count):
    """Messages until ``count`` have arrived on each topic at or after ``first_seq_time``."""
    got = {t: [] for t in topics}
    while min(len(v) for v in got.values()) < count:
        for topic, log_time, msg, _ in client.messages(1):
            if topic in got and log_time >= first_seq_time:
                got[topic].append((log_time, msg))
    return got


def test_a_protocol_client_subscribes_and_decodes_the_hand(sim_right, frames_right):
    sink = FoxgloveLiveSink("127.0.0.1:0", {"mesh_rate_hz": 10})
    client = None
    try:
        sink.write(LiveFrame(sim_right.frames[0], 0, hand=frames_right[0]))  # advertises the channels
        client = FoxgloveClient(sink.url)
        client.wait_for_topics(TOPICS)
        assert client.ws.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
        assert client.server_info["name"] == "fsglove"
        assert client.channels["/hand/right/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert client.channels["/hand/right/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert client.channels["/hand/right/tf"]["encoding"] == "json"
        client.subscribe(TOPICS)
        time.sleep(0.3)  # the subscription reaches the server's task before the frames below are logged
        n = 30
        start = frames_right[1].frame_time_ns
        for glove, hand in zip(sim_right.frames[1 : n + 1], frames_right[1 : n + 1]):
            sink.write(LiveFrame(glove, 0, hand=hand))
        got = _drain(client, TOPICS, start, n)
    finally:
        if client is not None:
            client.close()
        sink.close()
    by_time = {f.frame_time_ns: f for f in frames_right}
    for log_time, msg in got["/hand/right/tf"]:
        frame = by_time[log_time]
        transforms = msg["transforms"]
        assert len(transforms) == 1 + 15 + 5
        np.testing.assert_allclose(world_point(transforms, "right_wrist"), frame.world_p_wrist, atol=1e-9)
        for f, finger in enumerate(FINGERS):
            # The received chain of joint frames lands on the stream's own fingertip keypoints.
            np.testing.assert_allclose(world_point(transforms, f"right_{finger}_tip"), frame.keypoints[KP_TIPS[f]], atol=1e-6)
    meshes = [(t, m) for t, m in got["/hand/right/scene"] if len(m["entities"]) == 2]
    times = [t for t, _ in meshes]
    # 10 Hz mesh at 100 Hz frames: one mesh per 10 frames, exactly.
    assert len(meshes) == 3 and np.all(np.diff(times) == 100_000_000)
    model = load_hand_model("right")
    posed = HandTracker(sim_right.profile, model, with_vertices=True)
    with_vertices = {f.frame_time_ns: posed.process(g) for g, f in zip(sim_right.frames, frames_right)}
    for t, m in meshes:
        mesh = m["entities"][1]["triangles"][0]
        assert mesh["indices"] == model.faces.reshape(-1).tolist()
        points = np.array([[p["x"], p["y"], p["z"]] for p in mesh["points"]])
        # The hand stream's own posed mesh; points are sent rounded to 10 µm.
        np.testing.assert_allclose(points, with_vertices[t].vertices, atol=1e-5 / 2 + 1e-9)
    health = got["/glove/right/health"][0][1]
    assert len(health["imus"]) == 16 and all(i["fresh"] and not i["stale"] for i in health["imus"])
    assert health["joint_valid"] == [True] * 16


def test_sink_in_the_pipeline_reports_stale_imus_and_robot_joints(sim_right):
    """A ``Pipeline`` with the real hand and retarget (LEAP, mink) stages; IMU 5 goes missing half way."""
    from dataclasses import replace

    tracker = HandTracker(sim_right.profile, load_hand_model("right"))
    frames = []
    for i, f in enumerate(sim_right.frames[:40]):
        if i >= 20:
            samples = list(f.samples)
            samples[5] = replace(samples[5], status=ImuStatus.MISSING)
            f = replace(f, samples=samples, fresh=np.where(np.arange(16) == 5, False, f.fresh))
        frames.append(f)

    model = load_hand_model("right")
    stages = [HandStage(tracker), RetargetStage(load(GROUP_RETARGETERS, "mink")("leap_right", model=model))]
    sink = FoxgloveLiveSink("127.0.0.1:0", {"mesh_rate_hz": 0})
    client = None
    topics = ["/glove/right/health", "/robot/right/joints"]
    try:
        # A first run advertises the channels; the client subscribes before the second.
        assert Pipeline(stages, [_Forward(sink)]).run(frames[:1]).frames_out == 1
        client = FoxgloveClient(sink.url)
        client.wait_for_topics(topics)
        client.subscribe(topics)
        time.sleep(0.3)
        report = Pipeline(stages, [_Forward(sink)]).run(frames[1:])
        assert report.frames_out == 39 and not report.sink_errors
        got = _drain(client, topics, frames[1].frame_time_ns, 39)
    finally:
        if client is not None:
            client.close()
        sink.close()
    for log_time, msg in got["/glove/right/health"]:
        i = [f.frame_time_ns for f in frames].index(log_time)
        imu5 = msg["imus"][5]
        assert imu5["missing"] == (i >= 20) and imu5["fresh"] == (i < 20)
        assert [j for j, ok in enumerate(msg["joint_valid"]) if not ok] == ([] if i < 20 else [5, 6])
    results = {}
    check = HandTracker(sim_right.profile, model)
    retargeter = load(GROUP_RETARGETERS, "mink")("leap_right", model=model)
    for f in frames:
        results[f.frame_time_ns] = retargeter.step(check.process(f))
    for log_time, msg in got["/robot/right/joints"]:
        expected = results[log_time]
        assert msg["name"] == list(expected.joint_names) and len(msg["position"]) == 16
        np.testing.assert_allclose(msg["position"], expected.positions, atol=1e-9)


class _Forward:
    """Passes items to a sink that outlives one pipeline run (the pipeline closes its sinks)."""

    name = "forward"

    def __init__(self, sink):
        self.sink = sink

    def write(self, item):
        self.sink.write(item)

    def close(self):
        pass


def test_addresses_and_bind_errors_are_named():
    assert parse_address("10.0.0.2:9000", 8765) == ("10.0.0.2", 9000)
    assert parse_address(":9001", 8765) == ("127.0.0.1", 9001)
    assert parse_address("example", 8765) == ("example", 8765)
    with pytest.raises(ValueError, match="port 'x' is not a number"):
        parse_address("h:x", 8765)
    with pytest.raises(ValueError, match="outside 0..65535"):
        parse_address("h:70000", 8765)
    first = FoxgloveLiveSink("127.0.0.1:0")
    try:
        with pytest.raises(OSError, match=f"cannot serve on 127.0.0.1:{first.port}"):
            FoxgloveLiveSink(f"127.0.0.1:{first.port}")
    finally:
        first.close()


def test_fsglove_stream_serves_foxglove(tmp_path, sim_right):
    """The command end to end: sim glove over its serial path → pipeline → Foxglove server → protocol client."""
    port = free_port()
    profile = save_profile(sim_right.profile, tmp_path / "right.json")
    cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "stream", "--source", "sim:right,seed=2,duration=30",
           "--profile", str(profile), "--foxglove", f"127.0.0.1:{port}", "--duration", "20"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        client = connect_when_served(proc, f"ws://127.0.0.1:{port}")
        try:
            client.wait_for_topics(["/hand/right/tf"], timeout_s=30)
            client.subscribe(["/hand/right/tf"])
            msgs = client.messages(50, timeout_s=30)
        except Exception as exc:
            proc.terminate()
            raise AssertionError(f"{exc}; fsglove stream said: {proc.communicate(timeout=20)}") from exc
    finally:
        if client is not None:
            client.close()
        proc.terminate()
        out, err = proc.communicate(timeout=20)
    times = [t for _, t, _, _ in msgs]
    assert all(b > a for a, b in zip(times, times[1:]))  # strictly increasing frame times
    assert all(len(m["transforms"]) == 21 for _, _, m, _ in msgs)
    assert proc.returncode in (0, -15), err
