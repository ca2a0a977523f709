"""Glove frame ↔ fsglove.v1 message conversion and validation of received messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fsglove_sdk.datamodel import HandSide, ImuHealth, ImuStatus
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport.convert import (
    MessageError,
    encode_batch,
    frame_from_message,
    frame_to_message,
    health_from_message,
    health_to_message,
    hand_from_pb,
)
from transport_fixtures import expected_quat, make_frame


def test_frame_round_trip_keeps_every_field_and_shifts_host_times():
    frame = make_frame(seq=41, t_ns=5_000_000_000)
    frame.samples[7] = None
    frame.fresh[7] = False
    frame.age_ns[7] = -1
    msg = pb.GloveFrame.FromString(frame_to_message(frame).SerializeToString())
    assert len(msg.imus) == 15
    shift = -1_234_567
    back = frame_from_message(msg, "test-glove", HandSide.LEFT, shift_ns=shift)
    assert back.seq == 41 and back.hand is HandSide.LEFT and back.glove_id == "test-glove"
    assert back.frame_time_ns == frame.frame_time_ns + shift
    assert back.clock_offset_ns == frame.clock_offset_ns + shift
    assert back.samples[7] is None and not back.fresh[7] and back.age_ns[7] == -1
    np.testing.assert_array_equal(back.fresh, frame.fresh)
    np.testing.assert_array_equal(back.age_ns, frame.age_ns)
    for k in (0, 3, 15):
        a, b = frame.samples[k], back.samples[k]
        assert b.device_time_ns == a.device_time_ns and b.seq == a.seq and b.status == a.status
        assert b.host_time_ns == a.host_time_ns + shift
        # float32 on the wire
        np.testing.assert_allclose(b.quat, expected_quat(41, k), atol=1e-6)
        np.testing.assert_allclose(b.gyro, a.gyro, atol=1e-6)
        np.testing.assert_allclose(b.mag, a.mag, atol=1e-5)
    assert back.samples[15].status == ImuStatus.STALE


def _good_state(imu: int = 0) -> pb.ImuState:
    return pb.ImuState(imu=imu, fresh=True, quat=pb.Quaternion(w=1.0), acc=pb.Vector3(z=1.0))


@pytest.mark.parametrize(
    ("state", "needle"),
    [
        (pb.ImuState(imu=16, quat=pb.Quaternion(w=1.0)), "IMU index 16 outside 0..15"),
        (pb.ImuState(imu=3), "IMU 3 has no quaternion"),
        (pb.ImuState(imu=2, quat=pb.Quaternion(w=math.nan)), "not finite"),
        (pb.ImuState(imu=2, quat=pb.Quaternion(w=0.5)), "norm 0.5 is not 1"),
        (pb.ImuState(imu=2, quat=pb.Quaternion(w=1.0), status=64), "unknown bits"),
        (pb.ImuState(imu=2, quat=pb.Quaternion(w=1.0), gyro=pb.Vector3(x=math.inf)), "gyro"),
    ],
)
def test_malformed_imu_state_is_rejected_with_where_and_what(state, needle):
    msg = pb.GloveFrame(seq=9, imus=[_good_state(0), state])
    with pytest.raises(MessageError) as err:
        frame_from_message(msg, "g", HandSide.RIGHT)
    assert needle in str(err.value)
    assert "frame seq 9: imus[1]" in str(err.value)


def test_duplicate_imu_is_rejected():
    msg = pb.GloveFrame(seq=1, imus=[_good_state(4), _good_state(4)])
    with pytest.raises(MessageError, match="IMU 4 appears twice"):
        frame_from_message(msg, "g", HandSide.RIGHT)


def test_slightly_off_unit_quaternion_is_renormalised():
    msg = pb.GloveFrame(seq=1, imus=[pb.ImuState(imu=0, quat=pb.Quaternion(w=1.004))])
    frame = frame_from_message(msg, "g", HandSide.RIGHT)
    assert np.linalg.norm(frame.samples[0].quat) == pytest.approx(1.0, abs=1e-12)


def test_hand_values():
    assert hand_from_pb(pb.HAND_LEFT) is HandSide.LEFT
    with pytest.raises(MessageError, match="hand value 0"):
        hand_from_pb(pb.HAND_UNSPECIFIED)


def test_spliced_batch_parses_as_a_frame_batch():
    frames = [frame_to_message(make_frame(s, 1_000 + s)) for s in range(3)]
    header = pb.FrameBatch(session_id=77, dropped_frames=5, send_time_ns=99, glove_id="g", hand=pb.HAND_RIGHT)
    parsed = pb.FrameBatch.FromString(encode_batch([f.SerializeToString() for f in frames], header))
    assert parsed.session_id == 77 and parsed.dropped_frames == 5 and parsed.glove_id == "g"
    assert [f.seq for f in parsed.frames] == [0, 1, 2]
    assert parsed.frames[2] == frames[2]


def test_health_round_trip_and_validation():
    h = ImuHealth(imu=5, port="/dev/ttyUSB5", rate_hz=99.5, frames=10, crc_errors=2, gaps=1, last_seen_ns=1000, connected=True, last_error="x")
    back = health_from_message(health_to_message(h), shift_ns=10)
    assert back.last_seen_ns == 1010 and back.crc_errors == 2 and back.port == "/dev/ttyUSB5" and back.rate_hz == 99.5
    with pytest.raises(MessageError, match="IMU index 20"):
        health_from_message(pb.ImuHealth(imu=20))
    with pytest.raises(MessageError, match="rate"):
        health_from_message(pb.ImuHealth(imu=1, rate_hz=math.nan))
