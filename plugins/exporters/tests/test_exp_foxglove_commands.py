"""``--foxglove`` on ``fsglove view`` and ``fsglove teleop``: the stream's Foxglove sink on their live pipelines,
read by the independent protocol client (``websockets``)."""

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from foxglove_client import FoxgloveClient, connect_when_served, free_port, world_point

from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.datamodel import NUM_IMUS, ImuHealth
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.model_data import FINGERS, KP_TIPS
from fsglove_sdk.hand_stream import HandTracker

from fsglove_exporters.foxglove_live import FoxgloveLiveSink


class GatedSource:
    """Recorded frames behind the Source interface, released once the client has subscribed.

    With ``hold_open`` the source stays live after its last frame until ``end`` is set (or 30 s):
    the stream's end closes the sink's server, which drops what it still queues for a client.
    """

    def __init__(self, frames, hold_open: bool = False):
        self._frames = frames
        self.release = threading.Event()
        self.end = threading.Event()
        if not hold_open:
            self.end.set()
        self.closed = False

    def frames(self):
        self.release.wait(30.0)
        yield from self._frames
        self.end.wait(30.0)

    def health(self):
        return [ImuHealth(k, "", 100.0, 10, connected=True) for k in range(NUM_IMUS)]

    def calibration_captured(self, step):
        pass

    def close(self):
        self.closed = True


def test_the_viewer_sends_every_calibrated_frame(sim_right, tmp_path):
    """``ViewerApp`` with the Foxglove sink: every glove frame reaches the client, calibrated with the profile."""
    pytest.importorskip("viser")
    from fsglove_sdk.viewer.app import ViewerApp
    from fsglove_sdk.viewer.state import ViewerState

    profile = sim_right.profile
    frames = sim_right.frames[:60]
    state = ViewerState(load_hand_model, profile, "p.json")
    sink = FoxgloveLiveSink("127.0.0.1:0", {"hands": ["right"], "mesh_rate_hz": 0})
    source = GatedSource(frames, hold_open=True)
    app = ViewerApp(source, state, make_robot=None, port=0, fps=30.0, sinks=[sink])
    client = None
    topics = ["/hand/right/tf", "/glove/right/health"]
    try:
        app.start()
        client = FoxgloveClient(sink.url)
        client.wait_for_topics(topics)
        client.subscribe(topics)
        time.sleep(0.3)  # the subscription reaches the server's task before the frames flow
        source.release.set()
        app.render_once()  # the first render starts the reader
        got = {t: [] for t in topics}
        while min(len(v) for v in got.values()) < len(frames):
            for topic, log_time, msg, _ in client.messages(1, timeout_s=30):
                got[topic].append((log_time, msg))
            app.render_once()
    finally:
        source.end.set()
        if client is not None:
            client.close()
        app.stop()
    assert source.closed and app.sender_report.frames_out == len(frames) and not app.sender_report.sink_errors
    tracker = HandTracker(profile, load_hand_model("right"))
    expected = {f.frame_time_ns: tracker.process(f) for f in frames}
    assert [t for t, _ in got["/hand/right/tf"]] == [f.frame_time_ns for f in frames]
    for log_time, msg in got["/hand/right/tf"]:
        hand = expected[log_time]
        for f, finger in enumerate(FINGERS):
            # The received joint chain lands on the profile's calibrated fingertips of that frame.
            np.testing.assert_allclose(world_point(msg["transforms"], f"right_{finger}_tip"), hand.keypoints[KP_TIPS[f]], atol=1e-6)
    assert all(len(m["imus"]) == 16 and m["joint_valid"] == [True] * 16 for _, m in got["/glove/right/health"])


def test_the_viewer_sends_imu_health_while_calibrating(sim_right):
    """Without a profile there is no hand yet: the client gets the glove's IMU health, and no transforms."""
    pytest.importorskip("viser")
    from fsglove_sdk.viewer.app import ViewerApp
    from fsglove_sdk.viewer.state import ViewerState

    frames = sim_right.frames[:40]
    state = ViewerState(load_hand_model, None, "")
    sink = FoxgloveLiveSink("127.0.0.1:0", {"hands": ["right"], "mesh_rate_hz": 0})
    source = GatedSource(frames)
    app = ViewerApp(source, state, make_robot=None, port=0, fps=30.0, sinks=[sink])
    try:
        source.release.set()  # without a profile the app learns the hand from the first frame
        app.start()
        deadline = time.monotonic() + 30
        while not app.stream_ended:
            assert time.monotonic() < deadline, app.last_error
            time.sleep(0.01)
        assert app.sender_report.frames_out == len(frames)
    finally:
        app.stop()
    assert sink.sent == {"/glove/right/health": len(frames)}


def _read_command(cmd, port, topics, count, timeout_s=60):
    """Run ``cmd``, subscribe to ``topics`` on its Foxglove server, read ``count`` messages of each; (messages, stderr)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    got = {t: [] for t in topics}
    try:
        client = connect_when_served(proc, f"ws://127.0.0.1:{port}", timeout_s=timeout_s)
        try:
            client.wait_for_topics(topics, timeout_s=timeout_s)
            client.subscribe(topics)
            while min(len(v) for v in got.values()) < count:
                for topic, log_time, msg, _ in client.messages(1, timeout_s=timeout_s):
                    got[topic].append((log_time, msg))
        except Exception as exc:
            proc.send_signal(signal.SIGTERM)
            raise AssertionError(f"{exc}; the command said: {proc.communicate(timeout=30)}") from exc
    finally:
        if client is not None:
            client.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    return got, err, proc.returncode


def test_fsglove_view_serves_foxglove(tmp_path, sim_right):
    pytest.importorskip("viser")
    port = free_port()
    profile = save_profile(sim_right.profile, tmp_path / "right.json")
    cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "view", "--source", "sim:right,seed=2,duration=60",
           "--profile", str(profile), "--robot", "auto", "--port", "0", "--foxglove", f"127.0.0.1:{port}",
           "--duration", "40"]  # fmt: skip
    got, err, rc = _read_command(cmd, port, ["/hand/right/tf", "/glove/right/health", "/robot/right/joints"], 50)
    times = [t for t, _ in got["/hand/right/tf"]]
    assert all(b > a for a, b in zip(times, times[1:])), "frame times must increase"
    assert all(len(m["transforms"]) == 21 for _, m in got["/hand/right/tf"])
    assert all(len(m["imus"]) == 16 for _, m in got["/glove/right/health"])
    # The viewer's robot (--robot auto: the LEAP of the hand's side), retargeted for the senders on
    # every calibrated frame: its joints carry those frames' times.
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import load

    robot = load(GROUP_RETARGETERS, "mink")("leap_right", model=load_hand_model("right")).hand
    joint_times = [t for t, _ in got["/robot/right/joints"]]
    assert len(set(joint_times) & set(times)) >= 10 and all(b > a for a, b in zip(joint_times, joint_times[1:]))
    for _, msg in got["/robot/right/joints"]:
        assert msg["name"] == list(robot.joint_names)
        assert np.all(np.asarray(msg["position"]) >= robot.lower - 1e-9) and np.all(np.asarray(msg["position"]) <= robot.upper + 1e-9)
    assert rc in (0, -15), err


def test_fsglove_teleop_serves_foxglove(tmp_path, sim_right):
    """Teleop of the simulated LEAP bus: the robot joints Foxglove gets are the ones the retargeter commands."""
    sim_bus = pytest.importorskip("fsglove_leap.sim_bus")
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import load

    port = free_port()
    profile = save_profile(sim_right.profile, tmp_path / "right.json")
    with sim_bus.SimulatedLeapBus() as bus:
        cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "teleop", "--source", "sim:right,seed=2,duration=60",
               "--profile", str(profile), "--robot", "leap_right", "--port", bus.port, "--dry-run",
               "--foxglove", f"127.0.0.1:{port}"]  # fmt: skip
        got, err, rc = _read_command(cmd, port, ["/hand/right/tf", "/robot/right/joints"], 50)
    assert rc == 0 and "torque off" in err, err  # SIGTERM leaves through the output's close
    robot = load(GROUP_RETARGETERS, "mink")("leap_right", model=load_hand_model("right")).hand
    for _, msg in got["/robot/right/joints"]:
        assert msg["name"] == list(robot.joint_names)
        # Retargeted joint angles, inside the robot's limits.
        assert np.all(np.asarray(msg["position"]) >= robot.lower - 1e-9) and np.all(np.asarray(msg["position"]) <= robot.upper + 1e-9)
    assert all(len(m["transforms"]) == 21 for _, m in got["/hand/right/tf"])
