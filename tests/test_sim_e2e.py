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
    return frames, health, source.ground_truth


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
    frames, _, truth = run
    pairs, gt = _match(frames, truth)
    ticks = [i for _, i in pairs]
    assert len(set(ticks)) == len(ticks), "two emitted frames matched one tick"
    assert len(gt["frame_index"]) == round(DURATION_S * RATE_HZ)
    # The source starts streaming only once the driver holds every port open.
    assert len(ticks) >= 0.99 * len(gt["frame_index"]), (len(ticks), len(gt["frame_index"]))


def test_injected_faults_are_there(run):
    _, _, truth = run
    counts = truth.event_counts()
    total = NUM_IMUS * round(DURATION_S * RATE_HZ)
    assert 0.5 * 0.01 * total < counts["dropped"] < 2 * 0.01 * total
    assert counts["corrupted"] >= 3
    assert counts["overflow"] == 0


def test_stale_flags_equal_injected_losses(run):
    frames, _, truth = run
    pairs, gt = _match(frames, truth)
    mismatches = []
    for frame, i in pairs:
        lost = np.isin(gt["events"][i], (DROPPED, CORRUPTED, OVERFLOW))
        if not np.array_equal(frame.stale, lost):
            mismatches.append((i, np.flatnonzero(frame.stale).tolist(), np.flatnonzero(lost).tolist()))
    assert not mismatches, mismatches[:10]


def test_crc_errors_equal_injected_corruptions(run):
    _, health, truth = run
    corrupted = truth.event_counts()["corrupted"]
    assert sum(h.crc_errors for h in health) == corrupted
    per_imu = np.count_nonzero(truth.arrays()["events"] == CORRUPTED, axis=0)
    np.testing.assert_array_equal([h.crc_errors for h in health], per_imu)


def test_quaternions_match_ground_truth(run):
    frames, _, truth = run
    pairs, gt = _match(frames, truth)
    checked = 0
    for frame, i in pairs:
        fresh = frame.fresh & (gt["events"][i] == SENT)
        q = frame.quaternions()[fresh]
        np.testing.assert_allclose(np.abs(np.sum(q * gt["quat"][i][fresh], -1)), 1.0, atol=1e-5)
        checked += int(fresh.sum())
    assert checked > 0.9 * NUM_IMUS * len(pairs)


def test_spec_errors_are_named():
    with pytest.raises(ValueError, match="unknown option 'speed'"):
        SimulatedGloveSource.from_spec("left,speed=3")
    with pytest.raises(ValueError, match="seed='x' is not a valid int"):
        SimulatedGloveSource.from_spec("seed=x")
    with pytest.raises(ValueError, match="hand must be 'right' or 'left'"):
        SimulatedGloveSource.from_spec("middle")
