"""Shared simulator data for the exporter tests: real motion through the real hand stream."""

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker

from fsglove_exporters.simdata import simulate_glove_frames


def hand_frames(recording, with_vertices=False):
    tracker = HandTracker(recording.profile, load_hand_model(recording.profile.hand), with_vertices=with_vertices)
    return [tracker.process(f) for f in recording.frames]


@pytest.fixture(scope="session")
def sim_right():
    return simulate_glove_frames("right", duration_s=1.0, seed=3)


@pytest.fixture(scope="session")
def sim_left():
    return simulate_glove_frames("left", duration_s=1.0, seed=4)


@pytest.fixture(scope="session")
def frames_right(sim_right):
    return hand_frames(sim_right)


@pytest.fixture(scope="session")
def frames_left(sim_left):
    return hand_frames(sim_left)


def assert_glove_frames_equal(a, b):
    """Every field of every sample, bit for bit."""
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        for name in ("frame_time_ns", "glove_id", "seq", "clock_offset_ns", "hand"):
            assert getattr(fa, name) == getattr(fb, name), name
        assert np.array_equal(fa.fresh, fb.fresh) and fa.fresh.dtype == fb.fresh.dtype
        assert np.array_equal(fa.age_ns, fb.age_ns) and fa.age_ns.dtype == fb.age_ns.dtype
        for sa, sb in zip(fa.samples, fb.samples):
            assert (sa is None) == (sb is None)
            if sa is None:
                continue
            for name in ("imu", "device_time_ns", "host_time_ns", "seq", "status"):
                assert getattr(sa, name) == getattr(sb, name), name
            for name in ("quat", "acc", "gyro", "mag"):
                assert np.array_equal(getattr(sa, name), getattr(sb, name)), name
