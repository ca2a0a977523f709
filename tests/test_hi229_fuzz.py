"""HI229 decoder under random and corrupted input.

Two oracles:

* the list of records that were encoded: with at most three bit flips per frame
  outside the length field, garbage between frames and a truncated tail, CRC-16/XMODEM
  detects every corruption (Hamming distance 4 at these lengths), so the decoder must
  yield an in-order subsequence of the encoded records;
* an independent byte-at-a-time reference decoder, for input where a valid CRC can
  arise by chance (random bytes, frames spliced by dropped bytes, corrupted lengths:
  about one candidate in 65536 passes). The decoder must agree with it exactly,
  records and counters.
"""

from __future__ import annotations

import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fsglove_sdk.protocol.hi229 import (
    MAX_GWSOL_NODES,
    Hi229Decoder,
    Hi229Record,
    encode_gwsol,
    encode_imusol,
    encode_items,
)


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _crc_table()


def crc_xmodem(data: bytes) -> int:
    crc = 0
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ CRC_TABLE[(crc >> 8) ^ byte]
    return crc


SHORT_ITEMS = {
    0x90: ("<B", None),
    0xA0: ("<3h", np.array([1000.0, 1000.0, 1000.0])),
    0xB0: ("<3h", np.array([10.0, 10.0, 10.0])),
    0xC0: ("<3h", np.array([10.0, 10.0, 10.0])),
    0xD0: ("<3h", np.array([100.0, 100.0, 10.0])),
    0xD1: ("<4f", None),
    0xF0: ("<f", None),
}
SHORT_FIELD = {0x90: "imu_id", 0xA0: "acc", 0xB0: "gyro", 0xC0: "mag", 0xD0: "euler", 0xD1: "quat", 0xF0: "pressure"}


def reference_imusol(block: bytes) -> Hi229Record:
    v = struct.unpack("<BBHfI16f", block)
    a = np.array(v[5:], dtype=np.float64)
    return Hi229Record(v[1], v[4], a[12:16], a[0:3], a[3:6], a[6:9], a[9:12], v[3], (0x91,))


class Reference:
    """Byte-at-a-time decoder of the whole stream, written straight from the protocol description."""

    def __init__(self, stream: bytes) -> None:
        self.records: list[Hi229Record] = []
        self.frames = self.crc_errors = self.bad_length = self.unknown_tags = self.truncated_items = 0
        self.frame_bytes = 0
        i, n = 0, len(stream)
        while i + 6 <= n:
            if stream[i] != 0x5A or stream[i + 1] != 0xA5:
                i += 1
                continue
            length = stream[i + 2] | stream[i + 3] << 8
            if not 1 <= length <= 506:
                self.bad_length += 1
                i += 1
                continue
            if i + 6 + length > n:
                break
            payload = stream[i + 6 : i + 6 + length]
            if crc_xmodem(stream[i : i + 4] + payload) != (stream[i + 4] | stream[i + 5] << 8):
                self.crc_errors += 1
                i += 1
                continue
            self.frames += 1
            self.frame_bytes += 6 + length
            self._payload(payload)
            i += 6 + length

    def _payload(self, p: bytes) -> None:
        run: dict[str, object] = {}
        tags: list[int] = []

        def flush() -> None:
            if tags:
                self.records.append(
                    Hi229Record(
                        run.get("imu_id", -1),  # type: ignore[arg-type]
                        None,
                        run.get("quat"),  # type: ignore[arg-type]
                        run.get("acc"),  # type: ignore[arg-type]
                        run.get("gyro"),  # type: ignore[arg-type]
                        run.get("mag"),  # type: ignore[arg-type]
                        run.get("euler"),  # type: ignore[arg-type]
                        run.get("pressure"),  # type: ignore[arg-type]
                        tuple(tags),
                    )
                )
            run.clear()
            tags.clear()

        i = 0
        while i < len(p):
            tag = p[i]
            if tag == 0x91:
                if i + 76 > len(p):
                    self.truncated_items += 1
                    break
                flush()
                self.records.append(reference_imusol(p[i : i + 76]))
                i += 76
            elif tag == 0x62:
                if i + 8 > len(p) or i + 8 + 76 * p[i + 2] > len(p):
                    self.truncated_items += 1
                    break
                flush()
                for k in range(p[i + 2]):
                    block = p[i + 8 + 76 * k : i + 8 + 76 * (k + 1)]
                    if block[0] != 0x91:
                        self.unknown_tags += 1
                        return
                    self.records.append(reference_imusol(block))
                i += 8 + 76 * p[i + 2]
            elif tag in SHORT_ITEMS:
                fmt, scale = SHORT_ITEMS[tag]
                size = 1 + struct.calcsize(fmt)
                if i + size > len(p):
                    self.truncated_items += 1
                    break
                values = struct.unpack(fmt, p[i + 1 : i + size])
                if tag == 0x90 or tag == 0xF0:
                    value: object = values[0]
                elif scale is None:
                    value = np.array(values, dtype=np.float64)
                else:
                    value = np.array(values, dtype=np.float64) / scale
                run[SHORT_FIELD[tag]] = value
                tags.append(tag)
                i += size
            else:
                self.unknown_tags += 1
                break
        flush()


def random_frame(rng: random.Random) -> tuple[bytes, list[Hi229Record]]:
    """One random 0x91, 0x62 or short-item frame and the records it must decode to."""
    kind = rng.random()
    if kind < 0.5 or kind >= 0.8:
        nodes = [random_imusol(rng) for _ in range(1 if kind < 0.5 else rng.randint(0, MAX_GWSOL_NODES))]
        frame = encode_imusol(**nodes[0]) if kind < 0.5 else encode_gwsol(rng.randrange(256), nodes)
        return frame, [expected_imusol(a) for a in nodes]
    present = [t for t in SHORT_FIELD if rng.random() < 0.5] or [0xD1]
    values = {
        "imu_id": rng.randrange(256),
        "acc": np.array([rng.uniform(-16, 16) for _ in range(3)]),
        "gyro": np.array([rng.uniform(-2000, 2000) for _ in range(3)]),
        "mag": np.array([rng.uniform(-500, 500) for _ in range(3)]),
        "euler": np.array([rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(0, 360)]),
        "quat": np.array([rng.uniform(-1, 1) for _ in range(4)]),
        "pressure": rng.uniform(9e4, 1.1e5),
    }
    fields = {SHORT_FIELD[t]: values[SHORT_FIELD[t]] for t in present}
    record = Hi229Record(
        fields.get("imu_id", -1),  # type: ignore[arg-type]
        None,
        fields.get("quat"),  # type: ignore[arg-type]
        fields.get("acc"),  # type: ignore[arg-type]
        fields.get("gyro"),  # type: ignore[arg-type]
        fields.get("mag"),  # type: ignore[arg-type]
        fields.get("euler"),  # type: ignore[arg-type]
        fields.get("pressure"),  # type: ignore[arg-type]
    )
    scales = {"acc": 1000.0, "gyro": 10.0, "mag": 10.0, "euler": np.array([100.0, 100.0, 10.0])}
    expected = Hi229Record(
        fields.get("imu_id", -1),  # type: ignore[arg-type]
        None,
        None if "quat" not in fields else np.float32(fields["quat"]).astype(np.float64),
        *(None if k not in fields else np.round(fields[k] * scales[k]) / scales[k] for k in ("acc", "gyro", "mag", "euler")),
        None if "pressure" not in fields else float(np.float32(fields["pressure"])),
        tuple(present),
    )
    return encode_items(record), [expected]


def random_imusol(rng: random.Random) -> dict:
    return dict(
        imu_id=rng.randrange(256),
        timestamp_ms=rng.randrange(2**32),
        quat=[rng.uniform(-1, 1) for _ in range(4)],
        acc=[rng.uniform(-16, 16) for _ in range(3)],
        gyro=[rng.uniform(-2000, 2000) for _ in range(3)],
        mag=[rng.uniform(-500, 500) for _ in range(3)],
        euler=[rng.uniform(-180, 180) for _ in range(3)],
        pressure=rng.uniform(9e4, 1.1e5),
    )


def expected_imusol(args: dict) -> Hi229Record:
    def f32(v: object) -> np.ndarray:
        return np.asarray(v, dtype=np.float32).astype(np.float64)

    return Hi229Record(
        args["imu_id"],
        args["timestamp_ms"],
        f32(args["quat"]),
        f32(args["acc"]),
        f32(args["gyro"]),
        f32(args["mag"]),
        f32(args["euler"]),
        float(np.float32(args["pressure"])),
        (0x91,),
    )


def flip_bits(frame: bytes, rng: random.Random) -> bytes:
    """Flip 1..3 distinct bits outside the length field (bytes 2-3)."""
    positions = [b for b in range(8 * len(frame)) if not 16 <= b < 32]
    out = bytearray(frame)
    for bit in rng.sample(positions, rng.randint(1, 3)):
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def build_stream(rng: random.Random, splice: bool) -> tuple[bytes, list[Hi229Record]]:
    """A stream of random frames, some corrupted, with garbage and a truncated tail.

    With ``splice``, bytes are also dropped from inside frames and length fields hit.
    """
    parts: list[bytes] = []
    encoded: list[Hi229Record] = []
    for _ in range(rng.randint(1, 8)):
        frame, records = random_frame(rng)
        encoded += records
        roll = rng.random()
        if roll < 0.15:
            frame = flip_bits(frame, rng)
        elif roll < 0.25:
            parts.append(bytes(rng.randrange(256) for _ in range(rng.randint(1, 40))))
        elif splice and roll < 0.4:
            cut = rng.randrange(1, len(frame))
            frame = frame[:cut] + frame[cut + rng.randint(1, 20) :]
        elif splice and roll < 0.45:
            frame = frame[:2] + bytes([rng.randrange(256)]) + frame[3:]
        parts.append(frame)
    stream = b"".join(parts)
    if rng.random() < 0.3:
        stream = stream[: rng.randrange(len(stream) + 1)]
    return stream, encoded


def chunked(stream: bytes, rng: random.Random) -> list[bytes]:
    chunks, i = [], 0
    while i < len(stream):
        size = rng.choice((1, 2, 5, 13, 64, 82, 100, 600, 4096))
        chunks.append(stream[i : i + size])
        i += size
    return chunks


def run_decoder(chunks: list[bytes]) -> tuple[list[Hi229Record], Hi229Decoder]:
    decoder = Hi229Decoder()
    records: list[Hi229Record] = []
    for chunk in chunks:
        records += decoder.feed(chunk)
    return records, decoder


def assert_matches_reference(stream: bytes, records: list[Hi229Record], decoder: Hi229Decoder) -> None:
    ref = Reference(stream)
    assert records == ref.records
    for name in ("frames", "crc_errors", "bad_length", "unknown_tags", "truncated_items"):
        assert getattr(decoder, name) == getattr(ref, name), name
    assert ref.frame_bytes + decoder.bytes_skipped + decoder.buffered == len(stream)


def assert_in_order_subsequence(records: list[Hi229Record], encoded: list[Hi229Record]) -> None:
    remaining = iter(encoded)
    for record in records:
        assert any(record == candidate for candidate in remaining), record


FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=3000), st.randoms(use_true_random=False))
def test_random_bytes_never_raise_and_match_reference(data, rng):
    chunks = chunked(data, rng)
    records, decoder = run_decoder(chunks)
    assert_matches_reference(data, records, decoder)


SYNC_RICH = st.lists(
    st.one_of(
        st.just(b"\x5a\xa5"),
        st.just(b"\x5a"),
        st.binary(max_size=8),
        st.builds(lambda n: b"\x5a\xa5" + n.to_bytes(2, "little"), st.integers(0, 0xFFFF)),
        st.builds(lambda s: random_frame(random.Random(s))[0], st.integers(0, 2**32)),
    ),
    max_size=30,
)


@FUZZ
@given(SYNC_RICH, st.randoms(use_true_random=False))
def test_sync_rich_noise_matches_reference(parts, rng):
    data = b"".join(parts)
    records, decoder = run_decoder(chunked(data, rng))
    assert_matches_reference(data, records, decoder)


@FUZZ
@given(st.integers(0, 2**64), st.randoms(use_true_random=False))
def test_flips_garbage_and_truncation_yield_only_encoded_records(seed, chunk_rng):
    stream, encoded = build_stream(random.Random(seed), splice=False)
    records, decoder = run_decoder(chunked(stream, chunk_rng))
    assert_in_order_subsequence(records, encoded)
    assert_matches_reference(stream, records, decoder)


@FUZZ
@given(st.integers(0, 2**64), st.randoms(use_true_random=False))
def test_spliced_frames_match_reference(seed, chunk_rng):
    stream, _ = build_stream(random.Random(seed), splice=True)
    records, decoder = run_decoder(chunked(stream, chunk_rng))
    assert_matches_reference(stream, records, decoder)


def test_clean_stream_yields_every_encoded_record():
    rng = random.Random(1)
    frames, encoded = zip(*(random_frame(rng) for _ in range(300)))
    stream = b"".join(frames)
    records, decoder = run_decoder(chunked(stream, rng))
    assert records == [r for rs in encoded for r in rs]
    assert decoder.bytes_skipped == 0 and decoder.buffered == 0


@pytest.mark.slow
def test_seeded_corruption_100k_cases():
    strict = spliced = 0
    unencoded = 0
    for case in range(100_000):
        rng = random.Random(case)
        splice = case % 2 == 1
        stream, encoded = build_stream(rng, splice)
        if case % 10 == 0:
            stream = bytes(rng.randrange(256) for _ in range(rng.randint(0, 400))) + stream
        records, decoder = run_decoder(chunked(stream, rng))
        assert_matches_reference(stream, records, decoder)
        if splice:
            spliced += 1
            # A splice passes the CRC by chance about once in 65536: rare, never systematic.
            unencoded += sum(not any(r == e for e in encoded) for r in records)
        else:
            strict += 1
            assert_in_order_subsequence(records, encoded)
    assert strict == spliced == 50_000
    assert unencoded <= 10
