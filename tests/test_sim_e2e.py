"""End to end: simulated glove on 16 ptys → serial driver → synchronizer, checked against ground truth."""

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS
from fsglove_sdk.sim.ground_truth import CORRUPTED, DROPPED, OVERFLOW, SENT
from fsglove_sdk.sim.source import SimulatedGloveSource

DURATION_S = 6.0
RATE_HZ = 100


@pytest.fixture(scope="module")
def run():
    source = SimulatedGloveSource(hand="right", seed=21, rate_hz=RATE_HZ, duration_s=DURATION_S, profile="hi229")
    try:
        frames = list(source.frames())
        health = source.health()
    finally:
        source.close()
    return frames, health, source.ground_truth, source.serial.sync


def _match(frames, truth):
    """Emitted frame → ground-truth tick, by the device timestamp of its fresh samples (exact)."""
    gt = truth.arrays()
    tick_of = {(k, int(ms)): i for i, stamps in enumerate(gt["device_time_ms"]) for k, ms in enumerate(stamps)}
    pairs = []
    for frame in frames:
        ticks = {tick_of.get((int(k), frame.samples[k].device_time_ns // 1_000_000)) for k in np.flatnonzero(frame.fresh)}
        if len(ticks) == 1 and None not in ticks:
            pairs.append((frame, ticks.pop()))
    return pairs, gt


def test_frames_emitted(run):
    """Every tick the glove wrote is a frame, or part of a frame mixing ticks, or a reported gap.

    On an idle machine every tick is a frame; on a busy one the reader threads stall and
    ticks become gaps or mixed frames — never silently missing, never an invented frame.
    """
    frames, _, truth, sync = run
    pairs, gt = _match(frames, truth)
    ticks = [i for _, i in pairs]
    # No sample is emitted twice. A tick split over two frames (one IMU keyed a slot late while its
    # clock offset settles on a starved machine) holds each IMU once, and is rare.
    fresh_of: dict[int, np.ndarray] = {}
    for frame, i in pairs:
        assert not (fresh_of.get(i, np.zeros(NUM_IMUS, bool)) & frame.fresh).any(), f"tick {i}: a sample emitted twice"
        fresh_of[i] = fresh_of.get(i, np.zeros(NUM_IMUS, bool)) | frame.fresh
    assert len(ticks) - len(set(ticks)) <= 0.01 * len(ticks), "ticks split over two frames"
    assert len(gt["frame_index"]) == round(DURATION_S * RATE_HZ)
    # The source starts streaming only once the driver holds every port open.
    mixed = len(frames) - len(pairs)
    # A tick whose every sample was lost on the way (dropped, corrupted, overflowed) cannot be a frame.
    lost = int(np.isin(gt["events"], (DROPPED, CORRUPTED, OVERFLOW)).all(axis=1).sum())
    assert len(ticks) + 2 * mixed + sync.gap_frames + lost >= len(gt["frame_index"]), (len(ticks), mixed, sync.gap_frames, lost)
    assert len(frames) <= len(gt["frame_index"])


def test_frame_times_increase_and_every_frame_has_fresh_data(run):
    frames, _, _, _ = run
    times = np.array([f.frame_time_ns for f in frames])
    assert (np.diff(times) > 0).all()
    assert (np.diff([f.seq for f in frames]) > 0).all()
    assert all(f.fresh.any() for f in frames)


def test_injected_faults_are_there(run):
    _, _, truth, _ = run
    counts = truth.event_counts()
    total = NUM_IMUS * round(DURATION_S * RATE_HZ)
    assert 0.5 * 0.01 * total < counts["dropped"] < 2 * 0.01 * total
    assert counts["corrupted"] >= 3
    # An overflow (the port's buffer full: the reader starved for half a second) loses the sample as
    # a real line does; it is in the ground truth, and the stale-flag test holds it to be stale.


def test_stale_flags_are_the_injected_losses_plus_the_counted_late_samples(run):
    """An IMU is stale iff its sample was not there by the frame's deadline.

    A lost sample is always stale; any other stale slot is a sample that came after its
    deadline (or outside the slop, or lost to a nearer duplicate) — and each such sample
    is counted by the synchronizer. On an idle machine the extra count is 0.
    """
    frames, _, truth, sync = run
    pairs, gt = _match(frames, truth)
    extra = np.zeros(NUM_IMUS, dtype=int)
    for frame, i in pairs:
        lost = np.isin(gt["events"][i], (DROPPED, CORRUPTED, OVERFLOW))
        assert not (lost & frame.fresh).any(), f"tick {i}: IMUs {np.flatnonzero(lost & frame.fresh)} lost but fresh"
        extra += frame.stale & ~lost
    assert extra.sum() <= sync.late_dropped + sync.outside_slop + sync.superseded, (extra, sync.counters())


def test_crc_errors_equal_injected_corruptions(run):
    _, health, truth, _ = run
    corrupted = truth.event_counts()["corrupted"]
    assert sum(h.crc_errors for h in health) == corrupted
    per_imu = np.count_nonzero(truth.arrays()["events"] == CORRUPTED, axis=0)
    np.testing.assert_array_equal([h.crc_errors for h in health], per_imu)


def test_quaternions_match_ground_truth(run):
    """Every fresh sample carries its tick's quaternion (how many are fresh is the stale-flag test's business)."""
    frames, _, truth, _ = run
    pairs, gt = _match(frames, truth)
    checked = 0
    for frame, i in pairs:
        assert (gt["events"][i][frame.fresh] == SENT).all()
        q = frame.quaternions()[frame.fresh]
        np.testing.assert_allclose(np.abs(np.sum(q * gt["quat"][i][frame.fresh], -1)), 1.0, atol=1e-5)
        checked += int(frame.fresh.sum())
    # How many IMUs are fresh depends on the load; the stale-flag test accounts for every stale one.
    assert len(pairs) > 0 and checked >= len(pairs)


def test_spec_errors_are_named():
    with pytest.raises(ValueError, match="unknown option 'speed'"):
        SimulatedGloveSource.from_spec("left,speed=3")
    with pytest.raises(ValueError, match="seed='x' is not a valid int"):
        SimulatedGloveSource.from_spec("seed=x")
    with pytest.raises(ValueError, match="latency_ms=-1 must be >= 0"):
        SimulatedGloveSource.from_spec("latency_ms=-1")
    with pytest.raises(ValueError, match="hand must be 'right' or 'left'"):
        SimulatedGloveSource.from_spec("middle")
