"""The glove server's path: raw IMUSOL items through the synchronizer, the packed wire form, one reader thread."""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS, HandSide, ImuSample, ImuStatus
from fsglove_sdk.driver.config import GloveConfig, PortConfig
from fsglove_sdk.driver.source import SerialGloveSource
from fsglove_sdk.protocol.hi229 import HEADER_SIZE, encode_imusol
from fsglove_sdk.sync import ImuSynchronizer
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport.convert import MessageError, frame_bytes, frame_from_message, packed_frame_bytes

sys.path.insert(0, str(Path(__file__).parent))
from ptys import PtyPair  # noqa: E402

P = 10_000_000
T0 = 7_000_000_000


def stream(n_ticks: int, imus=range(NUM_IMUS), lost=frozenset(), seed=3):
    """(imu, device ns, host ns, seq, item) per sample: IMU 4 jitters by up to 3 ms, ``lost`` (k, n) never arrive."""
    rng = np.random.default_rng(seed)
    out = []
    for n in range(n_ticks):
        for k in imus:
            if (k, n) in lost:
                continue
            q = rng.normal(size=4)
            item = encode_imusol(k, 10 * n + k, q / np.linalg.norm(q), rng.normal(size=3), rng.normal(size=3),
                                 rng.normal(size=3))[HEADER_SIZE:]  # fmt: skip
            jitter = int(rng.integers(-3_000_000, 3_000_000)) if k == 4 else 0
            out.append((k, (10 * n + k) * 1_000_000, T0 + n * P + k * 25_000 + jitter, n, item))
    return out


def as_sample(k, dev, host, seq, item) -> ImuSample:
    data = np.frombuffer(item[12:76], dtype="<f4").astype(np.float64)
    return ImuSample(k, dev, host, seq, data[12:16], data[0:3], data[3:6], data[6:9])


def same_frames(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.seq, x.frame_time_ns, x.clock_offset_ns) == (y.seq, y.frame_time_ns, y.clock_offset_ns)
        np.testing.assert_array_equal(x.fresh, y.fresh)
        np.testing.assert_array_equal(x.age_ns, y.age_ns)
        for s, t in zip(x.samples, y.samples):
            assert (s is None) == (t is None)
            if s is not None:
                assert (s.imu, s.device_time_ns, s.host_time_ns, s.seq, int(s.status)) == (
                    t.imu, t.device_time_ns, t.host_time_ns, t.seq, int(t.status))  # fmt: skip
                for f in ("quat", "acc", "gyro", "mag"):
                    np.testing.assert_allclose(getattr(s, f), getattr(t, f), rtol=0, atol=2e-6)


def run_both(samples, imus=None, flush_every=NUM_IMUS):
    """The same stream through push (ImuSample) and push_item (raw items)."""
    kw = dict(imus=imus) if imus is not None else {}
    by_sample = ImuSynchronizer(100, 4_000_000, 200_000_000, "left", "g", **kw)
    by_item = ImuSynchronizer(100, 4_000_000, 200_000_000, "left", "g", **kw)
    a, b = [], []
    for i, s in enumerate(samples):
        a += by_sample.push(as_sample(*s))
        b += [f.to_glove_frame() for f in by_item.push_item(*s)]
        if i % flush_every == flush_every - 1:
            a += by_sample.flush(s[2] + 3_000_000)
            b += [f.to_glove_frame() for f in by_item.flush_packed(s[2] + 3_000_000)]
    return a, b, by_sample, by_item


def test_push_item_makes_the_frames_push_makes():
    lost = {(2, 5), (2, 6), (9, 30)} | {(11, n) for n in range(40, 80)}  # short losses and a 400-ms stall
    a, b, s1, s2 = run_both(stream(120, lost=lost))
    same_frames(a, b)
    assert s1.counters() == s2.counters() and (s1.late_per_imu == s2.late_per_imu).all()
    assert any(f.samples[11] is not None and f.samples[11].status == ImuStatus.MISSING for f in b)
    assert any(not f.fresh[2] for f in b) and s2.stale_imu_slots > 0


def test_push_item_with_a_subset_of_imus():
    imus = [0, 3, 5, 15]
    a, b, _, _ = run_both(stream(40, imus=imus, lost={(5, 10)}), imus=imus, flush_every=4)
    same_frames(a, b)
    assert all(f.samples[1] is None and f.age_ns[1] == -1 for f in b)


@pytest.mark.parametrize("form", ["packed", "packed from GloveFrame", "imus"])
def test_wire_forms_round_trip(form):
    sync = ImuSynchronizer(100, 4_000_000, 200_000_000, "right", "g", imus=list(range(1, NUM_IMUS)))
    frames = []
    for s in stream(30, imus=range(1, NUM_IMUS), lost={(6, 12), (6, 13)}):
        frames += sync.push_item(*s)
    frames += sync.flush_packed(T0 + 100 * P)
    encode = {"packed": packed_frame_bytes, "packed from GloveFrame": lambda f: packed_frame_bytes(f.to_glove_frame()),
              "imus": frame_bytes}[form]  # fmt: skip
    shift = 5_000
    back = [frame_from_message(pb.GloveFrame.FromString(encode(f)), "g", HandSide.RIGHT, shift) for f in frames]
    want = [f.to_glove_frame() for f in frames]
    for w in want:
        w.frame_time_ns += shift
        w.clock_offset_ns += shift
        for s in w.samples:
            if s is not None:
                s.host_time_ns += shift
    same_frames(back, want)
    assert all(f.samples[0] is None for f in back)  # never seen: left out
    assert any(f.samples[6].status == ImuStatus.STALE for f in back)


def test_packed_bytes_are_a_standard_protobuf_message():
    sync = ImuSynchronizer(100, 4_000_000, 200_000_000, "right", "g")
    frames = []
    for s in stream(3):
        frames += sync.push_item(*s)
    wire = packed_frame_bytes(frames[1])
    msg = pb.GloveFrame.FromString(wire)
    # The same message built field by field serializes to the same bytes.
    assert pb.GloveFrame(seq=msg.seq, frame_time_ns=msg.frame_time_ns, clock_offset_ns=msg.clock_offset_ns,
                         packed=msg.packed).SerializeToString() == wire  # fmt: skip
    assert list(msg.packed.imu) == list(range(NUM_IMUS)) and len(msg.packed.quat) == 4 * NUM_IMUS


def _packed(**fields) -> pb.GloveFrame:
    good = dict(imu=[0, 1], status=[0, 1], fresh=[True, False], age_ns=[0, 10], device_time_ns=[1, 2],
                host_time_ns=[3, 4], seq=[5, 6], quat=[1, 0, 0, 0, 0, 1, 0, 0], acc=[0] * 6, gyro=[0] * 6, mag=[0] * 6)  # fmt: skip
    good.update(fields)
    return pb.GloveFrame(seq=3, packed=pb.PackedImus(**good))


@pytest.mark.parametrize(
    ("fields", "needle"),
    [
        (dict(quat=[1, 0, 0, 0]), "quat holds 4 values, expected 8"),
        (dict(seq=[1]), "seq holds 1 values, expected 2"),
        (dict(imu=[0, 16]), "packed[1]: IMU index 16 outside 0..15"),
        (dict(imu=[2, 2]), "IMU 2 appears twice"),
        (dict(quat=[1, 0, 0, 0, math.nan, 0, 0, 0]), "not finite"),
        (dict(quat=[1, 0, 0, 0, 0.5, 0, 0, 0]), "norm 0.5 is not 1"),
        (dict(status=[0, 64]), "unknown bits"),
        (dict(gyro=[0, 0, 0, math.inf, 0, 0]), "gyro"),
    ],
)
def test_malformed_packed_frames_are_rejected_with_where_and_what(fields, needle):
    with pytest.raises(MessageError) as err:
        frame_from_message(_packed(**fields), "g", HandSide.RIGHT)
    assert needle in str(err.value) and "frame seq 3" in str(err.value)


def test_a_frame_with_both_forms_is_rejected():
    msg = _packed()
    msg.imus.add(imu=0, quat=pb.Quaternion(w=1.0))
    with pytest.raises(MessageError, match="both imus and packed"):
        frame_from_message(msg, "g", HandSide.RIGHT)


def test_one_reader_thread_reads_sixteen_ptys_without_loss():
    ptys = [PtyPair() for _ in range(NUM_IMUS)]
    config = GloveConfig(glove_id="g", hand="right", rate_hz=100, baud=115200, mode="9axis",
                         ports=tuple(PortConfig(url=p.path, imu=k) for k, p in enumerate(ptys)))  # fmt: skip
    before = threading.active_count()
    source = SerialGloveSource(config)
    try:
        assert source.reader.threads == 1 and threading.active_count() == before + 1
        # Warm-up ticks until every port delivers (a port opened on a loaded machine may flush
        # what came before it was ready), then counted ticks: each must arrive exactly once.
        # A device clock runs on through the pause below: stamp each tick with the time since start.
        t_start = time.monotonic()
        n = 0
        deadline = time.monotonic() + 10
        while not all(h.frames for h in source.health()) and time.monotonic() < deadline:
            for k, p in enumerate(ptys):
                p.write(encode_imusol(k, int((time.monotonic() - t_start) * 1000), [1.0, 0.0, 0.0, 0.0]))
            n += 1
            time.sleep(0.01)
        time.sleep(0.2)
        before = [h.frames for h in source.health()]
        n_ticks = 30
        for _ in range(n_ticks):
            for k, p in enumerate(ptys):
                p.write(encode_imusol(k, int((time.monotonic() - t_start) * 1000), [1.0, 0.0, 0.0, 0.0]))
            n += 1
            time.sleep(0.01)
        deadline = time.monotonic() + 5
        while sum(h.frames for h in source.health()) < sum(before) + n_ticks * NUM_IMUS and time.monotonic() < deadline:
            time.sleep(0.01)
        health = source.health()
        assert [h.frames - b for h, b in zip(health, before)] == [n_ticks] * NUM_IMUS  # none lost, none invented
        assert sum(h.crc_errors for h in health) == 0
        # The reader hands the synchronizer every sample it read. How they group into frames depends
        # on timing (a reader stalled past the frame deadline on a busy host makes late samples and
        # gaps), but every tick's slot is either emitted or reported as a gap.
        counters = source.sync.counters()
        assert counters["samples_in"] == sum(h.frames for h in health), counters
        assert counters["frames_emitted"] + counters["gap_frames"] >= n_ticks, (counters, source.sync.gaps)
    finally:
        source.close()
        for p in ptys:
            p.close()
