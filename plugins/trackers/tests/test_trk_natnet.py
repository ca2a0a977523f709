"""NatNet parsing against an independent packet generator, and the client against a server on loopback."""

import socket
import time

import numpy as np
import pytest
from natnet_packets import Body, Frame, frame_packet, frame_payload, model_definitions, packet, server_info

from fsglove_trackers.natnet import NatNetTracker, frame_time_ns, multicast_membership, natnet_pose, open_multicast_socket
from fsglove_trackers.natnet_protocol import (
    MocapFrame,
    NatNetError,
    RigidBodySample,
    encode_frame,
    parse_frame,
    parse_model_definitions,
    parse_server_info,
    split_packet,
)
from fsglove_trackers.natnet_server import NatNetServer

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


def _full_frame() -> Frame:
    bodies = [Body(3, (0.1, 0.2, 0.3), (0.0, 0.0, 0.6, 0.8)), Body(9, (-1.0, 1.5, 2.0), (0.0, 0.0, 0.0, 1.0), valid=False)]
    return Frame(
        number=1234, bodies=bodies, timestamp=12.5, mid_exposure=5_000_000, received=5_100_000, transmit=5_200_000, params=2,
        marker_sets=[("hand", 3), ("all", 5)], legacy_markers=2, skeletons=[[Body(1, (9, 9, 9), (0, 0, 0, 1))]],
        assets=[([Body(2, (8, 8, 8), (0, 0, 0, 1))], 2)], labeled_markers=4, force_plates=[[3, 0]], devices=[[2]],
    )  # fmt: skip


@pytest.mark.parametrize("version", VERSIONS)
def test_full_frame_parses(version):
    f = _full_frame()
    out = parse_frame(frame_payload(f, *version), version)
    assert out.frame_number == 1234 and out.params == 2
    assert out.timestamp_s == 12.5 and out.stamp_mid_exposure == 5_000_000 and out.stamp_transmit == 5_200_000
    assert [b.id for b in out.rigid_bodies] == [3, 9]
    np.testing.assert_allclose(out.rigid_bodies[0].position, (0.1, 0.2, 0.3), atol=1e-7)
    np.testing.assert_allclose(out.rigid_bodies[0].quat_xyzw, (0.0, 0.0, 0.6, 0.8), atol=1e-7)
    assert out.rigid_bodies[0].tracking_valid and not out.rigid_bodies[1].tracking_valid


@pytest.mark.parametrize("version", VERSIONS)
def test_encoder_matches_independent_generator(version):
    bodies = [Body(3, (0.5, 0.25, 0.125), (0.0, 0.0, 0.6, 0.8))]
    reference = frame_packet(Frame(7, bodies, timestamp=2.0, mid_exposure=11, received=12, transmit=13), *version)
    mine = encode_frame(MocapFrame(7, [RigidBodySample(3, (0.5, 0.25, 0.125), (0.0, 0.0, 0.6, 0.8), 0.0005, True)],
                                   2.0, 11, 12, 13, 0), version)  # fmt: skip
    # The reference writes a timecode and a precision timestamp; the encoder leaves them 0.
    ref = bytearray(reference)
    suffix = 4 + len(ref) - (4 + 4 + 8 + 24 + (8 if version[0] >= 4 else 0) + 2) - 4
    ref[suffix : suffix + 4] = bytes(4)
    if version[0] >= 4:
        ref[-10:-2] = bytes(8)
    assert bytes(ref) == mine


@pytest.mark.parametrize("version", [(3, 0), (4, 1)])
def test_every_truncation_is_a_named_error(version):
    payload = frame_payload(_full_frame(), *version)
    for cut in range(len(payload)):
        with pytest.raises(NatNetError, match="truncated|count|byte size|NUL|declared"):
            parse_frame(payload[:cut], version)


def test_inconsistent_counts_and_sizes_name_the_field():
    payload = bytearray(frame_payload(_full_frame(), 4, 1))
    bad = bytearray(payload)
    bad[4:8] = (-5).to_bytes(4, "little", signed=True)
    with pytest.raises(NatNetError, match=r"marker set count = -5 at byte 4"):
        parse_frame(bytes(bad), (4, 1))
    bad = bytearray(payload)
    bad[8:12] = (3).to_bytes(4, "little")  # marker-set byte size too small
    with pytest.raises(NatNetError, match="marker sets declared to end at byte"):
        parse_frame(bytes(bad), (4, 1))
    # A 3.x frame read as 4.1 misreads counts as sizes: an error, never a wrong pose.
    with pytest.raises(NatNetError):
        parse_frame(frame_payload(_full_frame(), 3, 0), (4, 1))


def test_wrong_version_is_refused():
    with pytest.raises(NatNetError, match="NatNet 2.9 is not supported"):
        parse_frame(frame_payload(_full_frame(), 3, 0), (2, 9))
    with pytest.raises(NatNetError, match="NatNet 5.0 is not supported"):
        parse_model_definitions(b"\0" * 4, (5, 0))


def test_header_checks():
    with pytest.raises(NatNetError, match="shorter than the 4-byte"):
        split_packet(b"\x07\x00")
    with pytest.raises(NatNetError, match="declares 100 payload bytes, got 3"):
        split_packet(b"\x07\x00\x64\x00abc")
    assert split_packet(packet(7, b"xyz") + b"trailing").payload == b"xyz"


@pytest.mark.parametrize("version", VERSIONS)
def test_model_definitions(version):
    pkt = split_packet(model_definitions({3: "hand", 9: "tool"}, *version))
    assert parse_model_definitions(pkt.payload, version).rigid_bodies == {3: "hand", 9: "tool"}


def test_server_info_with_and_without_connection_block():
    info = parse_server_info(split_packet(server_info(4, 1, freq=10_000_000)).payload)
    assert info.app_name == "Motive" and info.version == (4, 1) and info.clock_frequency_hz == 10_000_000
    assert info.multicast_group == "239.255.42.99" and info.data_port == 1511
    short = parse_server_info(split_packet(server_info(3, 0, with_connection=False)).payload)
    assert short.version == (3, 0) and short.clock_frequency_hz == 0
    with pytest.raises(NatNetError, match="server info: truncated"):
        parse_server_info(b"Motive")


def test_pose_conversion_and_clock():
    pose = natnet_pose(RigidBodySample(3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), 0.0, True), "hand", 5, 6, scale=0.001)
    np.testing.assert_allclose(pose.world_q_body, [0.8, 0.0, 0.0, 0.6])
    np.testing.assert_allclose(pose.world_p_body, [0.001, 0.002, 0.003])
    assert pose.valid and pose.tracker_time_ns == 5 and pose.host_time_ns == 6
    lost = natnet_pose(RigidBodySample(3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0.0, True), "hand", 0, 0)
    assert not lost.valid and np.array_equal(lost.world_q_body, [1.0, 0.0, 0.0, 0.0])
    frame = MocapFrame(1, [], 2.5, 30_000_000, 0, 0, 0)
    assert frame_time_ns(frame, 10_000_000) == 3_000_000_000
    assert frame_time_ns(frame, 0) == 2_500_000_000


class _RawServer:
    """A bare UDP endpoint that answers connect/model requests with generator packets and sends raw frames."""

    def __init__(self, version):
        self.version = version
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.client = None

    def serve_handshake(self, requests=2):
        for _ in range(requests):
            data, addr = self.sock.recvfrom(65536)
            self.client = addr
            if data[0] == 0:
                self.sock.sendto(server_info(*self.version), addr)
            elif data[0] == 4:
                self.sock.sendto(model_definitions({3: "hand"}, *self.version), addr)

    def send(self, data):
        self.sock.sendto(data, self.client)


@pytest.mark.parametrize("version", [(3, 1), (4, 1)])
def test_client_counts_bad_packets_duplicates_and_dropouts(version):
    server = _RawServer(version)
    import threading

    t = threading.Thread(target=server.serve_handshake)
    t.start()
    tracker = NatNetTracker("127.0.0.1", server.sock.getsockname()[1], local_ip="127.0.0.1", connect_timeout_s=2.0)
    t.join()
    try:
        assert tracker.rigid_bodies() == ["hand"]
        good = [frame_packet(Frame(n, [Body(3, (0.0, 0.0, float(n)), (0, 0, 0, 1))], mid_exposure=n * 1000), *version)
                for n in (1, 2, 2, 5)]  # fmt: skip
        server.send(good[0])
        server.send(good[0][:-7])  # truncated
        server.send(b"\x07\x00")  # shorter than a header
        server.send(packet(7, b"\xff" * 40))  # garbage counts
        for g in good[1:]:
            server.send(g)
        it = tracker.poses()
        got = [next(it) for _ in range(3)]
        assert [p.world_p_body[2] for p in got] == [1.0, 2.0, 5.0]
        assert [p.tracker_time_ns for p in got] == [1000, 2000, 5000]
        time.sleep(0.05)
        h = tracker.health()
        assert (h.bad_packets, h.duplicates, h.dropouts, h.frames) == (3, 1, 2, 3)
        assert "truncated" in h.last_error or "count" in h.last_error
    finally:
        tracker.close()
        server.sock.close()


def test_unsupported_server_version_is_an_error():
    server = _RawServer((2, 9))
    import threading

    t = threading.Thread(target=server.serve_handshake, args=(1,))
    t.start()
    with pytest.raises(NatNetError, match="NatNet 2.9 is not supported"):
        NatNetTracker("127.0.0.1", server.sock.getsockname()[1], local_ip="127.0.0.1", connect_timeout_s=1.0)
    t.join()
    server.sock.close()


def test_no_server_times_out_with_a_clear_message():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    with pytest.raises(TimeoutError, match="no NAT_SERVERINFO from 127.0.0.1"):
        NatNetTracker("127.0.0.1", sock.getsockname()[1], local_ip="127.0.0.1", connect_timeout_s=0.3)
    sock.close()


@pytest.mark.parametrize("natnet_version", [(3, 0, 0, 0), (4, 1, 0, 0)])
def test_client_and_server_on_loopback(natnet_version):
    server = NatNetServer({5: "dorsum"}, natnet_version=natnet_version, clock_frequency_hz=1_000_000)
    tracker = NatNetTracker.from_spec(f"//127.0.0.1:{server.address[1]}?local=127.0.0.1&timeout=2")
    try:
        assert server.wait_for_client(1.0) and tracker.rigid_bodies() == ["dorsum"]
        for n in range(1, 101):
            server.send_frame(MocapFrame(n, [RigidBodySample(5, (n * 0.01, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, True)],
                                         n / 100, n * 10_000, 0, 0, 0))  # fmt: skip
        it = tracker.poses()
        poses = [next(it) for _ in range(100)]
        assert [p.tracker_time_ns for p in poses] == [n * 10_000_000 for n in range(1, 101)]
        np.testing.assert_allclose([p.world_p_body[0] for p in poses], np.arange(1, 101) * 0.01, rtol=1e-6)
        assert all(p.body == "dorsum" for p in poses) and tracker.health().dropouts == 0
    finally:
        tracker.close()
        server.close()


def test_spec_errors_are_named():
    with pytest.raises(ValueError, match="unknown option 'bogus'"):
        NatNetTracker.from_spec("//127.0.0.1?bogus=1")
    with pytest.raises(ValueError, match="timeout='soon' is not a valid float"):
        NatNetTracker.from_spec("//127.0.0.1?timeout=soon")


def test_multicast_membership_and_join():
    assert multicast_membership("239.255.42.99", "127.0.0.1") == bytes([239, 255, 42, 99, 127, 0, 0, 1])
    with pytest.raises(ValueError, match="not a dotted IPv4"):
        multicast_membership("not-an-address")
    with pytest.raises(ValueError, match="not a multicast address"):
        open_multicast_socket("10.0.0.1", 0)
    try:
        sock = open_multicast_socket("239.255.42.99", 0, "127.0.0.1")
    except OSError as exc:
        pytest.skip(f"multicast join on loopback not available here: {exc}")
    sock.close()
