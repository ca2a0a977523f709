"""VMC sender, received by python-osc's own UDP server and replayed through a Unity-humanoid finger chain."""

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS, JOINT_PARENTS, KP_WRIST
from fsglove_sdk.pipeline import LiveFrame

from fsglove_exporters.vmc import VmcSender, unity_bone_names

# MANO joint → OpenPose keypoint (the joints, not the tips).
_KP_OF_JOINT = {0: KP_WRIST}
for _finger, _base in (("thumb", 1), ("index", 5), ("middle", 9), ("ring", 13), ("little", 17)):
    for _n, _j in enumerate(FINGER_JOINTS[_finger]):
        _KP_OF_JOINT[_j] = _base + _n

# Unity's humanoid finger chains: the parent of each finger bone (HumanBodyBones names).
def _unity_parents(side):
    names = unity_bone_names(HandSide.parse(side))
    return {names[j]: (names[JOINT_PARENTS[j]] if j else None) for j in range(16)}


def _unity_rotate(q_xyzw, v):
    """Unity's ``Quaternion * Vector3``."""
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _unity_mul(a, b):
    """Unity's ``Quaternion * Quaternion`` (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])  # fmt: skip


class Receiver:
    """A python-osc UDP server collecting VMC messages by bundle (one frame per /VMC/Ext/T).

    One thread handles the datagrams in arrival order, as a game engine's receiver does (a thread
    per datagram, python-osc's threading server, reorders them on a busy machine).
    """

    def __init__(self):
        self.frames = []
        self._bones = {}
        self.other = []
        self.lock = threading.Lock()
        d = Dispatcher()
        d.map("/VMC/Ext/Bone/Pos", self._bone)
        d.map("/VMC/Ext/T", self._time)
        d.map("/VMC/Ext/Root/Pos", lambda addr, *args: self.other.append((addr, args)))
        d.map("/VMC/Ext/OK", lambda addr, *args: self.other.append((addr, args)))
        self.server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def _time(self, addr, t):
        with self.lock:
            self._t = t

    def _bone(self, addr, name, *values):
        with self.lock:
            self._bones[name] = np.array(values, dtype=float)
            if len(self._bones) == 16:
                self.frames.append((self._t, self._bones))
                self._bones = {}

    def wait(self, count, timeout_s=10.0):
        deadline = time.monotonic() + timeout_s
        while len(self.frames) < count:
            assert time.monotonic() < deadline, f"received {len(self.frames)} of {count} frames"
            time.sleep(0.01)
        return self.frames[:count]

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


def _replay_chain(bones, side):
    """World positions (Unity axes) of the 16 bones by Unity's transform rules from their local poses."""
    parents = _unity_parents(side)
    world = {}

    def pose(name):
        if name not in world:
            p, q = bones[name][:3], bones[name][3:]
            parent = parents[name]
            if parent is None:
                world[name] = (p, q)
            else:
                pp, pq = pose(parent)
                world[name] = (pp + _unity_rotate(pq, p), _unity_mul(pq, q))
        return world[name]

    names = unity_bone_names(HandSide.parse(side))
    return np.array([pose(n)[0] for n in names])


@pytest.mark.parametrize("side", ["right", "left"])
def test_bone_rotations_reproduce_the_keypoints(receiver, request, side):
    frames = request.getfixturevalue(f"frames_{side}")[::4]
    sim = request.getfixturevalue(f"sim_{side}")
    sender = VmcSender(f"127.0.0.1:{receiver.port}")
    try:
        for glove, hand in zip(sim.frames[::4], frames):
            sender.write(LiveFrame(glove, 0, hand=hand))
            time.sleep(0.002)  # UDP on loopback: do not outrun the receiving thread's socket buffer
    finally:
        sender.close()
    got = receiver.wait(len(frames))
    assert sender.sent == len(frames)
    names = unity_bone_names(HandSide.parse(side))
    prefix = "Right" if side == "right" else "Left"
    assert names[0] == f"{prefix}Hand" and f"{prefix}IndexProximal" in names and f"{prefix}ThumbDistal" in names
    assert ("/VMC/Ext/OK", (1,)) in receiver.other
    assert ("/VMC/Ext/Root/Pos", ("root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)) in receiver.other
    worst = 0.0
    for (t, bones), frame in zip(got, frames):
        assert t == pytest.approx(frame.frame_time_ns / 1e9, rel=1e-7)  # OSC floats are 32-bit
        unity_world = _replay_chain(bones, side)
        model_world = unity_world * np.array([-1.0, 1.0, 1.0])  # Unity's left-handed axes back to the model frame
        expected = np.array([frame.keypoints[_KP_OF_JOINT[j]] for j in range(16)])
        worst = max(worst, float(np.abs(model_world - expected).max()))
    # 32-bit OSC floats (7 digits) through a 4-bone chain: measured 8 nm worst; 0.2 µm allowed.
    assert worst < 2e-7


def test_flat_hand_is_unity_t_pose(receiver, frames_right, sim_right):
    """Zero pose: every finger bone has identity local rotation and the right fingers point along Unity's +x."""
    from dataclasses import replace

    flat = replace(frames_right[0], pose=np.zeros((16, 3)), world_q_wrist=np.array([1.0, 0.0, 0.0, 0.0]))
    sender = VmcSender(f"127.0.0.1:{receiver.port}")
    try:
        sender.write(flat)
    finally:
        sender.close()
    (_, bones), = receiver.wait(1)
    for name, values in bones.items():
        np.testing.assert_allclose(values[3:], [0.0, 0.0, 0.0, 1.0], atol=1e-7)
    assert bones["RightMiddleProximal"][0] > 0.05  # knuckle 5+ cm toward the fingers: +x in Unity
    assert bones["RightMiddleIntermediate"][0] > 0.02 and abs(bones["RightMiddleIntermediate"][1]) < 0.01
    assert bones["RightThumbProximal"][2] > 0.0  # thumb forward (+z)


def test_fsglove_stream_sends_vmc(tmp_path, sim_right, receiver):
    profile = save_profile(sim_right.profile, tmp_path / "right.json")
    cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "stream", "--source", "sim:right,seed=2,duration=5",
           "--profile", str(profile), "--vmc", f"127.0.0.1:{receiver.port}", "--frames", "100"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "100 frames" in proc.stdout
    got = receiver.wait(90)  # UDP may lose a datagram under load; the stream sent 100
    times = [t for t, _ in got]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert set(got[0][1]) == set(unity_bone_names(HandSide.RIGHT))


def test_fsglove_stream_replays_a_recording(tmp_path, sim_right, receiver):
    """A replayed take keeps its recorded frame times: --max-age 0 streams it, the default says why it cannot."""
    from fsglove_exporters.mcap_writer import McapExporter

    take = tmp_path / "take.mcap"
    with McapExporter(str(take), {"profiles": [sim_right.profile]}) as ex:
        for f in sim_right.frames[:40]:
            ex.write(f)
    profile = save_profile(sim_right.profile, tmp_path / "right.json")
    base = [sys.executable, "-m", "fsglove_sdk.cli.main", "stream", "--source", f"replay:{take},speed=4",
            "--profile", str(profile), "--vmc", f"127.0.0.1:{receiver.port}"]  # fmt: skip
    proc = subprocess.run(base, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "pass --max-age 0" in proc.stderr and not receiver.frames
    proc = subprocess.run([*base, "--max-age", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = receiver.wait(36)  # of 40: UDP may lose a datagram under load
    recorded = np.array([f.frame_time_ns / 1e9 for f in sim_right.frames[:40]], dtype=np.float32)
    assert all(np.float32(t) in recorded for t, _ in got)  # the recorded frame times, as OSC's 32-bit floats
