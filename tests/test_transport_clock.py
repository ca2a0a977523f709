"""NTP offset estimation: robust selection and drift tracking against a known offset; its slewed application."""

from __future__ import annotations

import numpy as np
import pytest

from fsglove_sdk.transport.clock import ClockExchange, ClockOffsetEstimator, OneWayOffsetEstimator, SlewedOffset


def _exchange(rng, t_local, offset_ns, drift_ppm, jitter_ns):
    """One exchange against a remote clock ``remote = local - offset(t)``.

    Path delays are random and asymmetric: the downlink queues four times more than
    the uplink (a busy Wi-Fi access point), which biases any plain average.
    """
    up = 100_000 + rng.exponential(jitter_ns / 4)
    down = 100_000 + rng.exponential(jitter_ns)
    proc = 50_000
    t1 = t_local
    def remote(t):
        return t - (offset_ns + drift_ppm * 1e-6 * t)
    t2 = remote(t1 + up)
    t3 = remote(t1 + up + proc)
    t4 = t1 + up + proc + down
    return int(t1), int(t2), int(t3), int(t4)


def test_single_exchange_formula():
    ex = ClockExchange(t1=1000, t2=600, t3=700, t4=1200)
    # local = remote + 450 with 100 up, 100 down (offset ((1000-600)+(1200-700))/2)
    assert ex.offset_ns == 450 and ex.delay_ns == 100


def test_offset_within_1ms_under_heavy_asymmetric_jitter():
    rng = np.random.default_rng(3)
    est = ClockOffsetEstimator(window=64)
    offset = 37_500_000_000
    naive = []
    for i in range(64):
        t1, t2, t3, t4 = _exchange(rng, 10_000_000_000 + i * 100_000_000, offset, 0.0, jitter_ns=3_000_000)
        est.add(t1, t2, t3, t4)
        naive.append(ClockExchange(t1, t2, t3, t4).offset_ns)
    err = abs(est.offset_at(t4) - offset)
    assert err < 1_000_000
    # the filter must beat the plain average of the same exchanges
    assert err < abs(np.mean(naive) - offset)


def test_drift_is_tracked_by_the_fit():
    rng = np.random.default_rng(5)
    est = ClockOffsetEstimator(window=64)
    offset, drift = -2_000_000_000, 80.0  # 80 ppm: 5 ms over the 64 s window
    t = 0
    for i in range(64):
        t = 1_000_000_000 + i * 1_000_000_000
        est.add(*_exchange(rng, t, offset, drift, jitter_ns=500_000))
    truth = offset + drift * 1e-6 * t
    assert est.drift_ppm == pytest.approx(drift, abs=5.0)
    assert abs(est.offset_at(t) - truth) < 300_000
    median_only = ClockOffsetEstimator(window=64, min_drift_span_ns=10**15)
    rng = np.random.default_rng(5)
    for i in range(64):
        median_only.add(*_exchange(rng, 1_000_000_000 + i * 1_000_000_000, offset, drift, jitter_ns=500_000))
    assert abs(median_only.offset_at(t) - truth) > abs(est.offset_at(t) - truth)


def test_impossible_exchanges_are_counted_and_ignored():
    est = ClockOffsetEstimator()
    assert not est.add(100, 50, 40, 200)  # remote transmit before receive
    assert not est.add(100, 0, 1000, 200)  # server held it longer than the round trip
    assert est.rejected == 2 and not est.ready and est.offset_at(0) == 0
    assert est.add(100, 0, 10, 200)
    assert est.ready and est.offset_at(150) == 145


def test_one_way_offset_is_the_window_minimum_and_forgets_old_values():
    est = OneWayOffsetEstimator(window_ns=1_000)
    assert est.add(remote_ns=0, local_ns=500) == 500
    assert est.add(remote_ns=100, local_ns=900) == 500
    assert est.add(remote_ns=1000, local_ns=1450) == 450
    # the 450 sample ages out of the window; later, larger delays take over
    assert est.add(remote_ns=2000, local_ns=2700) == 700
    assert est.offset_ns == 700


def test_bad_parameters():
    with pytest.raises(ValueError, match="window"):
        ClockOffsetEstimator(window=0)
    with pytest.raises(ValueError, match="best_fraction"):
        ClockOffsetEstimator(best_fraction=0.0)


def test_a_jump_of_the_estimate_is_slewed_and_never_sends_times_back():
    """The estimate jumps 30 ms either way: mapped 10-ms frame times keep their order and
    spacing within 2 %, and reach the new offset after 30 ms / 2 % = 1.5 s of stream."""
    for jump in (-30_000_000, 30_000_000):
        slew = SlewedOffset(max_slew=0.02)
        remote = np.arange(0, 4_000_000_000, 10_000_000)
        target = np.where(remote < 1_000_000_000, 5_000_000, 5_000_000 + jump)
        mapped = np.array([t + slew.apply(int(o), int(t)) for t, o in zip(remote, target)])
        steps = np.diff(mapped)
        assert steps.min() >= 9_800_000 and steps.max() <= 10_200_000
        assert mapped[0] == 5_000_000
        settled = remote >= 1_000_000_000 + abs(jump) / 0.02 + 10_000_000
        assert (mapped[settled] - remote[settled] == 5_000_000 + jump).all()


def test_the_first_offset_and_a_restarted_remote_are_taken_at_once():
    slew = SlewedOffset()
    assert slew.apply(7_000_000, 1_000_000_000) == 7_000_000
    assert slew.apply(9_000_000, 1_010_000_000) == 7_200_000
    assert slew.apply(9_000_000, 500_000_000) == 9_000_000  # remote time went back: a new run
    slew.reset()
    assert slew.apply(-3, 600_000_000) == -3
    with pytest.raises(ValueError, match="max_slew"):
        SlewedOffset(max_slew=1.0)


def test_the_connect_burst_does_not_fake_a_drift():
    """A session as the gRPC client runs it: a burst of 8 exchanges 6 ms apart at connect, then one a
    second, on a busy host (a fifth of the legs delayed up to 40 ms). Pairs of burst exchanges, ms
    apart, once made drifts of thousands of ppm and offsets 50 ms off; after the burst the offset
    stays within 6 ms of the truth in every one of 100 sessions."""
    worst = 0.0
    for seed in range(100):
        rng = np.random.default_rng(seed)
        est = ClockOffsetEstimator()
        t0 = 1_000_000_000
        starts = [t0 + i * 6_000_000 for i in range(8)] + [t0 + (i + 1) * 1_000_000_000 for i in range(35)]
        for n, t1 in enumerate(starts):
            out, back = (rng.exponential(300_000) + (rng.random() < 0.2) * rng.uniform(0, 40e6) for _ in range(2))
            t2 = int(t1 + out)
            est.add(t1, t2, t2 + 50_000, int(t2 + 50_000 + back))
            if n >= 8:
                worst = max(worst, abs(est.offset_at(int(t2 + 50_000 + back))))
        assert abs(est.drift_ppm) <= 1000
    assert worst < 6_000_000, worst
