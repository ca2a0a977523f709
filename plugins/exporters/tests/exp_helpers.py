"""Assertions shared by the exporter tests."""

import numpy as np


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
