"""HI229 codec: wire layout, round trips, resynchronisation and counters."""

from __future__ import annotations

import struct
import subprocess
import sys

import numpy as np
import pytest

from fsglove_sdk.protocol.hi229 import (
    IMUSOL_TIME_QUAT,
    IMUSOL_FRAME_SIZE,
    MAX_GWSOL_NODES,
    MAX_PAYLOAD,
    TAG_ACC,
    TAG_EULER,
    TAG_GWSOL,
    TAG_GYRO,
    TAG_ID,
    TAG_IMUSOL,
    TAG_MAG,
    TAG_PRESSURE,
    TAG_QUAT,
    Hi229Decoder,
    Hi229Record,
    encode_frame,
    encode_gwsol,
    encode_imusol,
    encode_items,
)
from fsglove_sdk.rotations import quat_from_euler_xyz

COUNTERS = ("frames", "crc_errors", "bytes_skipped", "unknown_tags", "truncated_items", "bad_length")


def crc_xmodem(data: bytes) -> int:
    """Bitwise CRC-16/XMODEM (poly 0x1021, init 0, MSB first), independent of binascii."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def f32(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def imusol_args(rng: np.random.Generator, imu_id: int, timestamp_ms: int) -> dict:
    quat = rng.normal(size=4)
    return dict(
        imu_id=imu_id,
        timestamp_ms=timestamp_ms,
        quat=quat / np.linalg.norm(quat),
        acc=rng.normal(size=3),
        gyro=rng.normal(size=3) * 200,
        mag=rng.normal(size=3) * 40,
        euler=rng.uniform(-180, 180, size=3),
        pressure=float(rng.uniform(9e4, 1.1e5)),
    )


def expected_imusol(args: dict) -> Hi229Record:
    """What a 0x91 block must decode to: every float rounded to float32."""
    return Hi229Record(
        imu_id=args["imu_id"],
        timestamp_ms=args["timestamp_ms"],
        quat=f32(args["quat"]),
        acc=f32(args["acc"]),
        gyro=f32(args["gyro"]),
        mag=f32(args["mag"]),
        euler=f32(args["euler"]),
        pressure=float(np.float32(args["pressure"])),
        tags=(TAG_IMUSOL,),
    )


def counters(decoder: Hi229Decoder) -> dict[str, int]:
    return {name: getattr(decoder, name) for name in COUNTERS}


def decode_all(stream: bytes, chunk: int | None = None) -> tuple[list[Hi229Record], Hi229Decoder]:
    decoder = Hi229Decoder()
    step = chunk or max(len(stream), 1)
    records: list[Hi229Record] = []
    for i in range(0, len(stream), step):
        records += decoder.feed(stream[i : i + step])
    return records, decoder


def test_crc_is_xmodem_over_header_and_payload():
    assert crc_xmodem(b"123456789") == 0x31C3  # published CRC-16/XMODEM check value
    frame = encode_frame(b"\x90\x07")
    assert frame[:2] == b"\x5a\xa5"
    assert struct.unpack_from("<H", frame, 2)[0] == 2
    assert struct.unpack_from("<H", frame, 4)[0] == crc_xmodem(frame[:4] + frame[6:])


def test_imusol_frame_layout_matches_design_offsets():
    args = imusol_args(np.random.default_rng(1), imu_id=9, timestamp_ms=123456)
    frame = encode_imusol(**args)
    assert len(frame) == IMUSOL_FRAME_SIZE == 82
    payload = frame[6:]
    assert struct.unpack_from("<H", frame, 2)[0] == 76
    assert payload[0] == 0x91 and payload[1] == 9
    assert struct.unpack_from("<f", payload, 4)[0] == np.float32(args["pressure"])
    assert struct.unpack_from("<I", payload, 8)[0] == 123456
    for offset, key, size in ((12, "acc", 3), (24, "gyro", 3), (36, "mag", 3), (48, "euler", 3), (60, "quat", 4)):
        np.testing.assert_array_equal(struct.unpack_from(f"<{size}f", payload, offset), f32(args[key]))


def test_imusol_round_trip_is_float32_exact():
    rng = np.random.default_rng(2)
    args = [imusol_args(rng, i, 1000 * i + 7) for i in range(16)]
    records, decoder = decode_all(b"".join(encode_imusol(**a) for a in args))
    assert records == [expected_imusol(a) for a in args]
    for record in records:
        assert record.quat.shape == (4,) and record.quat.dtype == np.float64
        assert record.acc.shape == record.gyro.shape == record.mag.shape == record.euler.shape == (3,)
    assert counters(decoder) == dict.fromkeys(COUNTERS, 0) | {"frames": 16}


def test_imusol_euler_defaults_to_the_quaternion_zyx_angles():
    roll, pitch, yaw = np.radians([30.0, -50.0, 120.0])
    quat = quat_from_euler_xyz(roll, pitch, yaw)
    (record,) = Hi229Decoder().feed(encode_imusol(1, 0, quat))
    np.testing.assert_allclose(record.euler, [30.0, -50.0, 120.0], atol=1e-4)


def test_gwsol_layout_and_round_trip():
    rng = np.random.default_rng(3)
    args = [imusol_args(rng, 10 + i, 50 * i) for i in range(MAX_GWSOL_NODES)]
    frame = encode_gwsol(4, args)
    payload = frame[6:]
    assert len(payload) == 8 + 76 * MAX_GWSOL_NODES
    assert payload[:8] == bytes([TAG_GWSOL, 4, MAX_GWSOL_NODES, 0, 0, 0, 0, 0])
    assert all(payload[8 + 76 * i] == TAG_IMUSOL for i in range(MAX_GWSOL_NODES))
    records, decoder = decode_all(frame + encode_gwsol(5, args[:1]))
    assert records == [expected_imusol(a) for a in args + args[:1]]
    assert decoder.frames == 2


def test_gwsol_with_no_nodes_yields_nothing():
    records, decoder = decode_all(encode_gwsol(1, []))
    assert records == [] and decoder.frames == 1


SHORT_TAG_TOLERANCE = {
    "acc": 0.5e-3,
    "gyro": 0.05,
    "mag": 0.05,
    "euler": np.array([0.005, 0.005, 0.05]),
}


def short_values(rng: np.random.Generator) -> dict:
    quat = rng.normal(size=4)
    return dict(
        imu_id=int(rng.integers(0, 256)),
        acc=rng.uniform(-16, 16, size=3),
        gyro=rng.uniform(-2000, 2000, size=3),
        mag=rng.uniform(-300, 300, size=3),
        euler=np.array([rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(0, 360)]),
        quat=quat / np.linalg.norm(quat),
        pressure=float(rng.uniform(9e4, 1.1e5)),
    )


FIELD_TAG = {"imu_id": TAG_ID, "acc": TAG_ACC, "gyro": TAG_GYRO, "mag": TAG_MAG, "euler": TAG_EULER, "quat": TAG_QUAT, "pressure": TAG_PRESSURE}


@pytest.mark.parametrize("fields", [[f] for f in FIELD_TAG] + [list(FIELD_TAG), ["acc", "quat"]], ids=str)
def test_short_items_round_trip_within_quantisation(fields):
    rng = np.random.default_rng(4)
    for _ in range(20):
        values = short_values(rng)
        present = {k: values[k] for k in fields}
        record = Hi229Record(
            imu_id=present.get("imu_id", -1),
            timestamp_ms=None,
            quat=present.get("quat"),
            acc=present.get("acc"),
            gyro=present.get("gyro"),
            mag=present.get("mag"),
            euler=present.get("euler"),
            pressure=present.get("pressure"),
        )
        frame = encode_items(record)
        assert len(frame) == 6 + sum({TAG_ID: 2, TAG_QUAT: 17, TAG_PRESSURE: 5}.get(FIELD_TAG[f], 7) for f in fields)
        (decoded,) = Hi229Decoder().feed(frame)
        assert decoded.tags == tuple(FIELD_TAG[f] for f in FIELD_TAG if f in fields)
        assert decoded.imu_id == present.get("imu_id", -1)
        assert decoded.timestamp_ms is None
        for name, tolerance in SHORT_TAG_TOLERANCE.items():
            got = getattr(decoded, name)
            if name in present:
                assert got.shape == (3,) and got.dtype == np.float64
                assert np.all(np.abs(got - present[name]) <= tolerance + 1e-12), name
            else:
                assert got is None, name
        if "quat" in present:
            np.testing.assert_array_equal(decoded.quat, f32(present["quat"]))
        else:
            assert decoded.quat is None
        if "pressure" in present:
            assert decoded.pressure == float(np.float32(present["pressure"]))
        else:
            assert decoded.pressure is None


def test_euler_short_item_wire_order_and_scale():
    record = Hi229Record(-1, None, None, None, None, None, np.array([12.34, -5.67, 289.1]), None)
    payload = encode_items(record)[6:]
    assert payload[0] == TAG_EULER
    assert struct.unpack_from("<3h", payload, 1) == (1234, -567, 2891)


def test_encoders_reject_bad_input_naming_the_field():
    with pytest.raises(ValueError, match="acc"):
        encode_items(Hi229Record(-1, None, None, np.array([40.0, 0, 0]), None, None, None, None))
    with pytest.raises(ValueError, match="quat"):
        encode_imusol(1, 0, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="imu_id"):
        encode_imusol(256, 0, [1.0, 0, 0, 0])
    with pytest.raises(ValueError, match="timestamp_ms"):
        encode_imusol(1, 2**32, [1.0, 0, 0, 0])
    with pytest.raises(ValueError, match="at most 6"):
        encode_gwsol(1, [dict(imu_id=i, timestamp_ms=0, quat=[1.0, 0, 0, 0]) for i in range(7)])
    with pytest.raises(ValueError, match="no fields"):
        encode_items(Hi229Record(-1, None, None, None, None, None, None, None))
    with pytest.raises(ValueError, match="1..506"):
        encode_frame(b"")
    with pytest.raises(ValueError, match="1..506"):
        encode_frame(bytes(MAX_PAYLOAD + 1))


def mixed_stream() -> tuple[bytes, list[Hi229Record]]:
    """Frames of every kind with garbage, a CRC failure and a bad header between them, and what it decodes to."""
    rng = np.random.default_rng(5)
    a, b, c, d = (imusol_args(rng, i, 10 * i) for i in range(4))
    items = Hi229Record(7, None, f32([0.5, 0.5, 0.5, 0.5]), np.array([0.001, -0.002, 1.0]), None, None, None, 1013.25)
    bad_crc = bytearray(encode_imusol(**d))
    bad_crc[30] ^= 0x10
    stream = b"".join(
        [
            b"\x00\x11garbage\xff",
            encode_imusol(**a),
            encode_gwsol(2, [b, c]),
            b"\x5a\xa5\x00\x00\x12\x34",
            encode_items(items),
            bytes(bad_crc),
            b"\x5a",
            encode_imusol(**d),
            b"\x5a\xa5\xff\x01",
        ]
    )
    expected = [expected_imusol(x) for x in (a, b, c)]
    expected.append(Hi229Record(7, None, items.quat, items.acc, None, None, None, 1013.25, (TAG_ID, TAG_ACC, TAG_QUAT, TAG_PRESSURE)))
    expected.append(expected_imusol(d))
    return stream, expected


def test_mixed_stream_decodes_in_order_with_exact_counters():
    stream, expected = mixed_stream()
    records, decoder = decode_all(stream)
    assert records == expected
    assert counters(decoder) == {
        "frames": 4,
        "crc_errors": 1,
        "bytes_skipped": 10 + 6 + 82 + 1,
        "unknown_tags": 0,
        "truncated_items": 0,
        "bad_length": 1,
    }
    # The trailing sync + length may start a frame: held back, not skipped.
    assert decoder.buffered == 4


def test_every_split_point_gives_identical_results():
    stream, expected = mixed_stream()
    _, whole = decode_all(stream)
    for split in range(len(stream) + 1):
        decoder = Hi229Decoder()
        records = decoder.feed(stream[:split]) + decoder.feed(stream[split:])
        assert records == expected, split
        assert counters(decoder) == counters(whole), split
        assert decoder.buffered == whole.buffered, split


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, 83, 4096])
def test_fixed_chunk_sizes_give_identical_results(chunk):
    stream, expected = mixed_stream()
    _, whole = decode_all(stream)
    records, decoder = decode_all(stream, chunk)
    assert records == expected
    assert counters(decoder) == counters(whole)


def test_large_batches_match_per_frame_decoding():
    rng = np.random.default_rng(6)
    args = [imusol_args(rng, i % 16, i) for i in range(5000)]
    stream = b"".join(encode_imusol(**a) for a in args)
    expected = [expected_imusol(a) for a in args]
    assert decode_all(stream)[0] == expected
    assert decode_all(stream, IMUSOL_FRAME_SIZE)[0] == expected


def test_accepts_bytes_bytearray_and_memoryview():
    frame = encode_imusol(3, 5, [1.0, 0, 0, 0])
    for data in (frame, bytearray(frame), memoryview(frame)):
        (record,) = Hi229Decoder().feed(data)
        assert record.imu_id == 3 and record.timestamp_ms == 5


def clean_frames(rng: np.random.Generator, count: int) -> tuple[list[bytes], list[Hi229Record]]:
    """0x91 frames with no sync pattern after their own, so skipped-byte counts are exact."""
    frames, expected = [], []
    while len(frames) < count:
        args = imusol_args(rng, len(frames), len(frames))
        frame = encode_imusol(**args)
        if b"\x5a\xa5" not in frame[1:] and frame[-1] != 0x5A:
            frames.append(frame)
            expected.append(expected_imusol(args))
    return frames, expected


def test_garbage_before_and_between_frames_is_skipped_and_counted():
    rng = np.random.default_rng(7)
    frames, expected = clean_frames(rng, 5)
    noise = [bytes(rng.integers(0, 0x5A, size=int(n), dtype=np.uint8)) for n in (0, 17, 1, 300, 5)]
    stream = b"".join(g + f for g, f in zip(noise, frames)) + b"tail garbage"
    records, decoder = decode_all(stream, chunk=13)
    assert records == expected
    assert decoder.bytes_skipped == sum(map(len, noise)) + len(b"tail garbage")
    assert decoder.frames == 5 and decoder.crc_errors == 0 and decoder.buffered == 0


def test_crc_failures_are_dropped_and_counted_exactly():
    rng = np.random.default_rng(8)
    frames, expected = clean_frames(rng, 40)
    broken = {3, 4, 17, 39}
    stream = bytearray()
    for i, frame in enumerate(frames):
        frame = bytearray(frame)
        if i in broken:
            # Payload, CRC field, payload, payload: every part of a frame the CRC covers or carries.
            frame[[10, 4, 81, 6][sorted(broken).index(i)]] ^= 0x01
        stream += frame
    records, decoder = decode_all(bytes(stream), chunk=100)
    assert records == [r for i, r in enumerate(expected) if i not in broken]
    assert decoder.crc_errors == len(broken)
    assert decoder.bytes_skipped == IMUSOL_FRAME_SIZE * len(broken)
    assert decoder.frames == len(frames) - len(broken)


def test_corrupted_length_costs_at_most_the_frames_it_covers():
    rng = np.random.default_rng(9)
    frames, expected = clean_frames(rng, 10)
    first = bytearray(frames[0])
    first[2] = 200  # claims a 200-byte payload: swallows the next frames until its CRC fails
    records, decoder = decode_all(bytes(first) + b"".join(frames[1:]))
    assert records == expected[1:]
    assert decoder.crc_errors == 1 and decoder.frames == 9


def test_truncated_frame_waits_for_the_rest():
    frame = encode_imusol(2, 99, [0.0, 1.0, 0.0, 0.0])
    decoder = Hi229Decoder()
    for cut in (1, 2, 5, 6, 40, 81):
        decoder.reset()
        assert decoder.feed(frame[:cut]) == []
        assert decoder.buffered == cut
        (record,) = decoder.feed(frame[cut:])
        assert record.imu_id == 2 and record.timestamp_ms == 99
    assert decoder.bytes_skipped == 0 and decoder.frames == 6


def test_unknown_tag_ends_the_payload_keeping_what_came_before():
    a = encode_imusol(1, 11, [1.0, 0, 0, 0])[6:]
    cases = [
        (bytes([TAG_ID, 4, TAG_ACC]) + struct.pack("<3h", 1000, 0, -1000) + b"\x77\x01\x02", [(4, (TAG_ID, TAG_ACC))]),
        (a + b"\x33" + a, [(1, (TAG_IMUSOL,))]),
        (b"\x00" + a, []),
        (a + bytes([TAG_ID, 8]) + a + b"\xee", [(1, (TAG_IMUSOL,)), (8, (TAG_ID,)), (1, (TAG_IMUSOL,))]),
    ]
    for payload, want in cases:
        records, decoder = decode_all(encode_frame(payload))
        assert [(r.imu_id, r.tags) for r in records] == want, payload[:4]
        assert decoder.frames == 1 and decoder.unknown_tags == 1 and decoder.truncated_items == 0
    (record,) = decode_all(encode_frame(cases[0][0]))[0]
    np.testing.assert_array_equal(record.acc, [1.0, 0.0, -1.0])


def test_gwsol_block_without_imusol_tag_keeps_earlier_blocks():
    frame = bytearray(encode_gwsol(1, [dict(imu_id=i, timestamp_ms=i, quat=[1.0, 0, 0, 0]) for i in range(3)]))
    frame[6 + 8 + 76 * 2] = 0x44
    records, decoder = decode_all(encode_frame(bytes(frame[6:])))
    assert [r.imu_id for r in records] == [0, 1]
    assert decoder.unknown_tags == 1


def test_item_cut_short_by_the_payload_end_is_dropped_and_counted():
    imusol = encode_imusol(5, 0, [1.0, 0, 0, 0])[6:]
    gw = encode_gwsol(1, [dict(imu_id=i, timestamp_ms=i, quat=[1.0, 0, 0, 0]) for i in range(3)])[6:]
    cases = [
        (bytes([TAG_ID, 4, TAG_ACC, 1, 2, 3]), [(4, (TAG_ID,))]),
        (imusol[:70], []),
        (imusol + imusol[:75], [(5, (TAG_IMUSOL,))]),
        (gw[: 8 + 76 * 2 + 10], []),
        (gw[:2], []),
        (bytes([TAG_QUAT]) + bytes(15), []),
    ]
    for payload, want in cases:
        records, decoder = decode_all(encode_frame(payload))
        assert [(r.imu_id, r.tags) for r in records] == want
        assert decoder.truncated_items == 1 and decoder.frames == 1 and decoder.unknown_tags == 0


def test_largest_payload_is_accepted():
    imusol = encode_imusol(5, 0, [1.0, 0, 0, 0])[6:]
    payload = imusol * 6 + (bytes([TAG_PRESSURE]) + struct.pack("<f", 2.5)) * 10
    assert len(payload) == MAX_PAYLOAD
    records, decoder = decode_all(encode_frame(payload))
    assert len(records) == 7 and records[-1].tags == (TAG_PRESSURE,) * 10 and records[-1].pressure == 2.5
    assert decoder.bad_length == 0


@pytest.mark.parametrize("length", [0, MAX_PAYLOAD + 1, 0xFFFF])
def test_bad_length_header_is_skipped(length):
    rng = np.random.default_rng(10)
    frames, expected = clean_frames(rng, 2)
    header = b"\x5a\xa5" + struct.pack("<HH", length, 0x1111)
    records, decoder = decode_all(frames[0] + header + frames[1])
    assert records == expected
    assert decoder.bad_length == 1
    assert decoder.bytes_skipped == len(header)


def test_reset_drops_buffered_bytes_and_keeps_counters():
    frame = encode_imusol(6, 1, [1.0, 0, 0, 0])
    decoder = Hi229Decoder()
    decoder.feed(b"junk" + frame)
    assert decoder.feed(frame[:50]) == []
    decoder.reset()
    assert decoder.buffered == 0
    (record,) = decoder.feed(frame)
    assert record.imu_id == 6
    assert decoder.frames == 2 and decoder.bytes_skipped == 4


def test_non_finite_floats_in_a_valid_frame_pass_through():
    quat = [np.nan, np.inf, -np.inf, 0.0]
    (record,) = Hi229Decoder().feed(encode_imusol(1, 0, quat, euler=[0.0, 0.0, 0.0]))
    assert np.isnan(record.quat[0]) and record.quat[1] == np.inf and record.quat[2] == -np.inf


def test_record_equality():
    base = Hi229Record(1, 2, np.array([np.nan, 0, 0, 0]), None, None, None, None, float("nan"), (TAG_IMUSOL,))
    same = Hi229Record(1, 2, np.array([np.nan, 0, 0, 0]), None, None, None, None, float("nan"), (TAG_IMUSOL,))
    assert base == same
    assert base != Hi229Record(1, 2, np.array([np.nan, 0, 0, 1]), None, None, None, None, float("nan"), (TAG_IMUSOL,))
    assert base != Hi229Record(1, 2, np.array([np.nan, 0, 0, 0]), np.zeros(3), None, None, None, float("nan"), (TAG_IMUSOL,))
    assert base != Hi229Record(1, 2, np.array([np.nan, 0, 0, 0]), None, None, None, None, None, (TAG_IMUSOL,))
    assert base != Hi229Record(1, 3, np.array([np.nan, 0, 0, 0]), None, None, None, None, float("nan"), (TAG_IMUSOL,))


def test_codec_imports_neither_torch_nor_scipy():
    code = "import sys, fsglove_sdk.protocol.hi229; print(sorted(m for m in ('torch', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_feed_items_returns_the_raw_imusol_items_feed_decodes():
    """Whole frames, split reads, gateway frames, short items and garbage: the same records, in order."""
    rng = np.random.default_rng(7)
    args = [imusol_args(rng, k, 10 * k) for k in range(6)]
    short = Hi229Record(4, None, np.array([1.0, 0, 0, 0]), None, None, None, None, None)
    stream = (
        b"\x00\x5a" + encode_imusol(**args[0]) + encode_items(short) + b"junk" + encode_gwsol(9, args[1:4])
        + encode_imusol(**args[4]) + encode_imusol(**args[5])
    )  # fmt: skip
    for step in (1, 7, 82, len(stream)):
        a, b = Hi229Decoder(), Hi229Decoder()
        records, items = [], []
        for i in range(0, len(stream), step):
            records += a.feed(stream[i : i + step])
            items += b.feed_items(stream[i : i + step])
        assert len(items) == len(records) == 7
        for rec, item in zip(records, items):
            if rec.timestamp_ms is None:
                assert item == rec  # short items stay records
                continue
            assert isinstance(item, bytes) and len(item) == 76 and item[0] == 0x91
            assert IMUSOL_TIME_QUAT.unpack_from(item) == (rec.timestamp_ms, *rec.quat.tolist())
            (again,) = Hi229Decoder().feed(encode_frame(item))
            assert again == rec
        assert (b.frames, b.crc_errors, b.bytes_skipped, b.buffered) == (a.frames, a.crc_errors, a.bytes_skipped, a.buffered)


def test_feed_items_fast_path_still_checks_the_crc():
    frame = bytearray(encode_imusol(3, 5, [1.0, 0, 0, 0]))
    frame[40] ^= 0xFF
    decoder = Hi229Decoder()
    assert decoder.feed_items(bytes(frame)) == []
    assert decoder.crc_errors == 1 and decoder.frames == 0
