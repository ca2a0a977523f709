"""No datagram ends a tracker receiver; receivers bind loopback by default; NatNet trusts only its server."""

import socket
import threading
import time

import numpy as np
import pytest
from natnet_packets import Body, Frame, frame_packet, model_definitions, server_info

from fsglove_sdk.datamodel import RigidBodyPose

from fsglove_trackers.natnet import NatNetTracker
from fsglove_trackers.udp_json import PacketError, UdpJsonTracker, encode_packet, parse_packet

GOOD = '"v": 1, "body": "h", "t_ns": 5, "q": [1, 0, 0, 0]'


def _wait(predicate, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


HOSTILE = {
    "400-digit integer": ("{" + GOOD + ', "p": [' + "9" * 400 + ", 0, 0]}").encode(),
    "2000-deep nesting": ("{" + GOOD + ', "p": ' + "[" * 2000 + "]" * 2000 + "}").encode(),
    "5000-digit integer": ("{" + GOOD + ', "p": [' + "1" * 5000 + ", 0, 0]}").encode()[:4096],
    "huge t_ns": ('{"v": 1, "body": "h", "t_ns": ' + "9" * 30 + ', "p": [0, 0, 0], "q": [1, 0, 0, 0]}').encode(),
    "long body name": ('{"v": 1, "body": "' + "b" * 500 + '", "t_ns": 5, "p": [0, 0, 0], "q": [1, 0, 0, 0]}').encode(),
    "v true": ('{"v": true, "body": "h", "t_ns": 5, "p": [0, 0, 0], "q": [1, 0, 0, 0]}').encode(),
}


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_datagram_is_a_packet_error(name):
    with pytest.raises(PacketError):
        parse_packet(HOSTILE[name], 0)


def test_udp_receiver_survives_every_hostile_datagram():
    tracker = UdpJsonTracker("127.0.0.1", 0)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for data in HOSTILE.values():
            sender.sendto(data, tracker.address)
        assert _wait(lambda: tracker.health().bad_packets == len(HOSTILE))
        pose = RigidBodyPose("dorsum", 7, 0, np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))
        sender.sendto(encode_packet(pose, frame=1), tracker.address)
        got = next(tracker.poses())
        assert got.body == "dorsum" and got.tracker_time_ns == 7
        assert tracker.health().frames == 1 and tracker.health().bad_packets == len(HOSTILE)
    finally:
        sender.close()
        tracker.close()


def test_udp_receiver_bounds_the_number_of_bodies():
    from fsglove_trackers.udp_json import MAX_BODIES

    tracker = UdpJsonTracker("127.0.0.1", 0)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(MAX_BODIES + 5):
            pose = RigidBodyPose(f"b{i}", i, 0, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
            sender.sendto(encode_packet(pose), tracker.address)
        assert _wait(lambda: tracker.health().bad_packets == 5)
        assert len(tracker.rigid_bodies()) == MAX_BODIES and "bodies this receiver tracks" in tracker.health().last_error
    finally:
        sender.close()
        tracker.close()


def test_udp_port_only_spec_binds_loopback():
    tracker = UdpJsonTracker.from_spec("0")
    try:
        assert tracker.address[0] == "127.0.0.1"
    finally:
        tracker.close()
    network = UdpJsonTracker.from_spec("//0.0.0.0:0")
    try:
        assert network.address[0] == "0.0.0.0"
    finally:
        network.close()
    with pytest.raises(ValueError, match="port 99999 is outside 0..65535"):
        UdpJsonTracker.from_spec("99999")


class _Server:
    """NatNet server endpoint on 127.0.0.1 answering the handshake in ``version``."""

    def __init__(self, version):
        self.version = version
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.client = None

    def handshake(self):
        for _ in range(2):
            data, addr = self.sock.recvfrom(65536)
            self.client = addr
            reply = server_info(*self.version) if data[0] == 0 else model_definitions({3: "hand"}, *self.version)
            self.sock.sendto(reply, addr)


def _connected(version):
    server = _Server(version)
    t = threading.Thread(target=server.handshake)
    t.start()
    tracker = NatNetTracker("127.0.0.1", server.sock.getsockname()[1], local_ip="127.0.0.1", connect_timeout_s=2.0)
    t.join()
    return server, tracker


def _frame(n):
    return Frame(n, [Body(3, (0.0, 0.0, float(n)), (0, 0, 0, 1))], mid_exposure=n * 1000)


def test_spoofed_server_info_from_another_address_is_ignored():
    server, tracker = _connected((4, 1))
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        spoofer.bind(("127.0.0.2", 0))
    except OSError as exc:
        pytest.skip(f"no second loopback address here: {exc}")
    try:
        spoofer.sendto(server_info(3, 0), server.client)
        spoofer.sendto(frame_packet(_frame(99), 3, 0), server.client)
        assert _wait(lambda: tracker.health().bad_packets == 2)
        assert "from 127.0.0.2" in tracker.health().last_error
        assert tracker.server_info.version == (4, 1)
        server.sock.sendto(frame_packet(_frame(1), 4, 1), server.client)
        pose = next(tracker.poses())
        assert pose.world_p_body[2] == 1.0 and pose.body == "hand"
    finally:
        spoofer.close()
        tracker.close()
        server.sock.close()


def test_server_info_changing_version_is_ignored():
    server, tracker = _connected((4, 1))
    try:
        server.sock.sendto(server_info(3, 0), server.client)
        server.sock.sendto(server_info(9, 0), server.client)
        assert _wait(lambda: tracker.health().bad_packets == 2)
        assert tracker.server_info.version == (4, 1)
        server.sock.sendto(frame_packet(_frame(2), 4, 1), server.client)
        assert next(tracker.poses()).world_p_body[2] == 2.0
    finally:
        tracker.close()
        server.sock.close()


def test_natnet_rejects_bad_ports_and_hosts():
    with pytest.raises(ValueError, match="outside 1..65535"):
        NatNetTracker("127.0.0.1", 70000)
    with pytest.raises(ValueError, match="cannot resolve server"):
        NatNetTracker("no-such-host.invalid", 1510)


def test_natnet_binds_loopback_for_a_local_server():
    server = _Server((4, 1))
    t = threading.Thread(target=server.handshake)
    t.start()
    tracker = NatNetTracker("127.0.0.1", server.sock.getsockname()[1], connect_timeout_s=2.0)
    t.join()
    try:
        assert tracker._command.getsockname()[0] == "127.0.0.1"
    finally:
        tracker.close()
        server.sock.close()
