"""ImuSynchronizer: approximate-time grouping of 16 IMU streams into glove frames."""

from __future__ import annotations

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS, HandSide, ImuSample, ImuStatus
from fsglove_sdk.sync import ImuSynchronizer

P = 10_000_000  # 100 Hz period, ns
SLOP = 4_000_000
STALE = 200_000_000
LAT = 2_000_000
T0 = 5_000_000_000


def make_sync(**kw) -> ImuSynchronizer:
    args = dict(rate_hz=100, slop_ns=SLOP, stale_limit_ns=STALE, hand=HandSide.LEFT, glove_id="g1", latency_ns=LAT)
    args.update(kw)
    return ImuSynchronizer(**args)


def sample(k: int, n: int, host: int | None = None, dev_skew: int = 0) -> ImuSample:
    """Sample ``n`` of IMU ``k``; its quat encodes (k, n) so tests can see which sample landed where."""
    return ImuSample(
        imu=k,
        device_time_ns=n * P + k * 1_234_567 + dev_skew,
        host_time_ns=T0 + n * P + k * 20_000 if host is None else host,
        seq=n,
        quat=np.array([1.0, k, n, 0.0]),
    )


def run(sync: ImuSynchronizer, samples: list[ImuSample], end_ns: int | None = None) -> list:
    frames = []
    for s in samples:
        frames += sync.push(s)
    if end_ns is not None:
        frames += sync.flush(end_ns)
    return frames


def stream(n_frames: int, skip: set[tuple[int, int]] = frozenset()) -> list[ImuSample]:
    return [sample(k, n) for n in range(n_frames) for k in range(NUM_IMUS) if (k, n) not in skip]


def sample_n(frame, k: int) -> int:
    return int(frame.samples[k].quat[2])


def run_through_stall(sync: ImuSynchronizer, stall_until: int, end: int) -> list:
    """Frames 0-19, then the reader stalls until frame ``stall_until``'s time while the server keeps
    flushing (the slots become a gap), delivers the backlog at once, and streams on to ``end``."""
    out = run(sync, stream(20))
    stall_end = T0 + stall_until * P
    for now in range(T0 + 20 * P, stall_end, P):
        out += sync.flush(now)
    backlog = [sample(k, n, host=stall_end + n * 1000 + k) for n in range(20, stall_until) for k in range(NUM_IMUS)]
    out += run(sync, backlog)
    return out + run(sync, stream(end)[stall_until * NUM_IMUS :])


def test_perfect_streams_give_one_full_frame_per_period():
    sync = make_sync()
    frames = run(sync, stream(50))
    assert len(frames) == 50  # the last frame completes on its 16th sample, no flush needed
    for n, f in enumerate(frames):
        assert f.seq == n
        assert f.fresh.all()
        assert (f.age_ns == 0).all()
        assert [sample_n(f, k) for k in range(NUM_IMUS)] == [n] * NUM_IMUS
        assert all(s.status == ImuStatus.OK for s in f.samples)
        assert f.hand is HandSide.LEFT and f.glove_id == "g1"
        assert abs(f.frame_time_ns - (T0 + n * P)) < 400_000
    steps = np.diff([f.frame_time_ns for f in frames])
    assert np.all(np.abs(steps - P) < 100_000)
    assert sync.frames_emitted == 50 and sync.samples_in == 800 and sync.stale_imu_slots == 0


def test_dropped_sample_marks_exactly_that_imu_stale_in_that_frame():
    sync = make_sync()
    frames = run(sync, stream(40, skip={(5, 20)}))
    assert len(frames) == 40
    for n, f in enumerate(frames):
        expect = np.ones(NUM_IMUS, bool)
        if n == 20:
            expect[5] = False
        assert np.array_equal(f.fresh, expect), n
    stale = frames[20].samples[5]
    assert sample_n(frames[20], 5) == 19  # carries the last value
    assert stale.status == ImuStatus.STALE
    assert frames[20].age_ns[5] == frames[20].frame_time_ns - stale.host_time_ns
    assert 0.9 * P < frames[20].age_ns[5] < 1.1 * P
    assert frames[19].samples[5].status == ImuStatus.OK  # the held copy did not touch the fresh one
    assert sync.stale_imu_slots == 1


def test_duplicates_are_dropped_and_counted():
    sync = make_sync()
    samples = stream(10)
    dup = [sample(3, 4, host=T0 + 4 * P + 500_000), sample(3, 4, host=T0 + 5 * P)]
    frames = run(sync, samples[: 16 * 5] + dup + samples[16 * 5 :])
    assert sync.duplicates == 2
    assert len(frames) == 10 and all(f.fresh.all() for f in frames)
    assert sample_n(frames[5], 3) == 5


def test_sample_older_than_an_emitted_frame_is_dropped_as_late():
    sync = make_sync()
    frames = run(sync, stream(10))
    late = sample(2, 3, dev_skew=1)  # distinct device time, frame 3 long gone
    assert sync.push(late) == []
    assert sync.late_dropped == 1
    assert len(frames) == 10


def test_small_reordering_across_imus_is_harmless():
    # Each IMU's samples arrive in order (one port, one reader), but the 16 reader
    # threads hand them over with up to 1.5 ms of scheduling delay, so IMUs
    # interleave across frame boundaries and host times are not in push order.
    rng = np.random.default_rng(3)
    samples = stream(40)
    handover = [s.host_time_ns + int(rng.integers(0, 1_500_000)) for s in samples]
    reordered = [samples[i] for i in np.argsort(handover, kind="stable")]
    hosts = [s.host_time_ns for s in reordered]
    assert any(b < a for a, b in zip(hosts, hosts[1:]))
    sync = make_sync()
    frames = run(sync, reordered, end_ns=T0 + 39 * P + SLOP + LAT + 1_000_000)
    assert len(frames) == 40
    assert all(f.fresh.all() for f in frames)
    for n, f in enumerate(frames):
        assert [sample_n(f, k) for k in range(NUM_IMUS)] == [n] * NUM_IMUS
    assert sync.late_dropped == 0


def test_lost_sample_does_not_hold_back_later_frames():
    sync = make_sync()
    out = run(sync, stream(3, skip={(9, 1)}))
    # Frame 1 lacks IMU 9, but IMU 9 has already delivered frame 2: frame 1 goes out at once.
    assert len(out) == 3
    assert np.flatnonzero(~out[1].fresh).tolist() == [9]


def test_incomplete_frame_waits_for_its_deadline():
    sync = make_sync()
    out = run(sync, [sample(k, 0) for k in range(NUM_IMUS) if k != 2])
    assert out == []
    t_frame = T0  # first sample anchors the grid
    assert sync.flush(t_frame + SLOP + LAT - 1) == []
    (frame,) = sync.flush(t_frame + SLOP + LAT + 1)
    assert not frame.fresh[2] and frame.fresh.sum() == 15
    assert frame.samples[2] is None and frame.age_ns[2] == -1  # never seen


def test_silent_imu_goes_stale_then_missing_and_stops_holding_frames():
    sync = make_sync()
    n_frames, stop = 60, 10
    skip = {(7, n) for n in range(stop, n_frames)}
    frames = []
    emitted_on_push = 0
    for s in stream(n_frames, skip):
        out = sync.push(s)
        frames += out
        emitted_on_push += bool(out)
    frames += sync.flush(T0 + (n_frames - 1) * P + SLOP + LAT + 1_000_000)
    assert len(frames) == n_frames
    last_host = T0 + (stop - 1) * P + 7 * 20_000
    for n, f in enumerate(frames):
        fresh_expected = np.ones(NUM_IMUS, bool)
        if n >= stop:
            fresh_expected[7] = False
        assert np.array_equal(f.fresh, fresh_expected)
        if n >= stop:
            age = f.frame_time_ns - last_host
            assert f.age_ns[7] == age
            assert sample_n(f, 7) == stop - 1
            assert f.samples[7].status == (ImuStatus.MISSING if age > STALE else ImuStatus.STALE)
    statuses = [f.samples[7].status for f in frames[stop:]]
    assert ImuStatus.STALE in statuses and ImuStatus.MISSING in statuses
    first_missing = statuses.index(ImuStatus.MISSING)
    assert all(s == ImuStatus.STALE for s in statuses[:first_missing])
    assert all(s == ImuStatus.MISSING for s in statuses[first_missing:])
    # Once IMU 7 is past the stale limit, frames complete on the last live IMU's sample.
    assert emitted_on_push >= n_frames - (STALE // P) - 3
    assert sync.stale_imu_slots == n_frames - stop


def test_jittered_host_times_within_slop_group_correctly():
    rng = np.random.default_rng(11)
    n_frames = 200
    samples = []
    for n in range(n_frames):
        hosts = T0 + n * P + rng.integers(-2_000_000, 2_000_001, NUM_IMUS)
        for k in np.argsort(hosts):
            samples.append(sample(int(k), n, host=int(hosts[k])))
    sync = make_sync()
    frames = run(sync, samples, end_ns=T0 + (n_frames - 1) * P + SLOP + LAT + 1_000_000)
    assert len(frames) == n_frames
    for n, f in enumerate(frames):
        assert f.fresh.all(), n
        assert [sample_n(f, k) for k in range(NUM_IMUS)] == [n] * NUM_IMUS
        assert abs(f.frame_time_ns - (T0 + n * P)) < 2_000_000


@pytest.mark.parametrize("rate_error", [0.005, -0.005])
def test_grid_follows_imu_rate_mismatch(rate_error):
    # IMUs 0.5 % fast or slow against the host clock: a fixed grid would slide off them within 1 s.
    period = int(P / (1 + rate_error))
    samples = [sample(k, n, host=T0 + n * period + k * 10_000) for n in range(1500) for k in range(NUM_IMUS)]
    sync = make_sync()
    frames = run(sync, samples, end_ns=T0 + 1499 * period + SLOP + LAT + 1_000_000)
    assert len(frames) == 1500
    assert sum(not f.fresh.all() for f in frames) == 0
    assert sync.outside_slop == 0


def test_late_scheduled_reader_keeps_its_sample_in_its_frame():
    # IMU 4's reader thread runs 8 ms late on frame 30 (past the 4 ms slop); its
    # device timestamp still says when the sample was taken.
    samples = stream(40)
    late = samples[30 * 16 + 4]
    late.host_time_ns += 8_000_000
    samples.remove(late)
    samples.insert(31 * 16 + 3, late)  # handed over among frame 31's samples
    sync = make_sync()
    frames = run(sync, samples)
    assert len(frames) == 40 and all(f.fresh.all() for f in frames)
    assert frames[30].samples[4] is late and sync.outside_slop == 0


def test_grid_recovers_from_a_startup_burst():
    # The first three ticks arrive back to back 20 ms late (a device catching up on
    # its backlog): the first keys are too late and the grid is anchored off.
    samples = []
    for n in range(60):
        for k in range(NUM_IMUS):
            host = T0 + 2 * P + n * 30_000 + k * 1_000 if n < 3 else T0 + n * P + k * 20_000
            samples.append(sample(k, n, host=host))
    sync = make_sync()
    frames = run(sync, samples)
    settled = [f for f in frames if f.fresh.all() and sample_n(f, 0) >= 5]
    assert len(settled) == 55
    for f in settled:
        assert len({sample_n(f, k) for k in range(NUM_IMUS)}) == 1
        assert abs(f.frame_time_ns - (T0 + sample_n(f, 0) * P)) < 1_000_000


def test_all_imus_silent_is_a_gap_not_frames_then_resumes():
    sync = make_sync()
    frames = run(sync, stream(5))
    # Silence is not data: no frame of repeated stale values, one gap event instead.
    assert sync.flush(T0 + 5 * P + 10 * STALE) == []
    assert len(sync.gaps) == 1
    gap = sync.gaps[0]
    assert gap.first_seq == 5 and STALE // P <= gap.frames <= STALE // P + 3
    assert gap.start_ns > frames[-1].frame_time_ns and gap.end_ns >= gap.start_ns
    assert sync.flush(T0 + 5 * P + 20 * STALE) == []
    t1 = T0 + 5 * P + 30 * STALE
    resumed = run(sync, [sample(k, 100 + n, host=t1 + n * P + k) for n in range(5) for k in range(NUM_IMUS)])
    assert len(resumed) == 5 and all(f.fresh.all() for f in resumed)
    # seq counts grid slots: the jump over the silence equals the time it lasted, in periods.
    jump = resumed[0].seq - frames[-1].seq
    assert abs(jump - round((resumed[0].frame_time_ns - frames[-1].frame_time_ns) / P)) <= 1
    assert [f.seq for f in resumed] == list(range(resumed[0].seq, resumed[0].seq + 5))


def test_samples_delivered_after_a_stall_never_step_time_back():
    """A reader stalls 300 ms, then delivers its backlog: no frame time repeats or reverses."""
    sync = make_sync()
    out = run_through_stall(sync, 50, 60)
    times = [f.frame_time_ns for f in out]
    assert all(b > a for a, b in zip(times, times[1:])), "frame times must increase strictly"
    seqs = [f.seq for f in out]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    assert all(f.fresh.any() for f in out), "no frame without a fresh IMU"
    # Slots were skipped until the stale limit paused the grid; every backlog sample for a
    # skipped slot is counted late for its own IMU, the rest re-anchor the grid after the gap.
    assert STALE // P <= sync.gap_frames <= STALE // P + 3
    assert (sync.late_per_imu == sync.gap_frames).all()
    assert sync.late_dropped == NUM_IMUS * sync.gap_frames


def test_a_stall_longer_than_a_second_keeps_every_sample_at_its_own_time():
    """A busy host stalls the reader 1.5 s: the backlog's device times run on, so it is a
    delivery delay, not a device clock restart. No sample may be presented as fresh in a
    frame seconds after it was taken (each fresh sample lies within the slop of its frame)."""
    sync = make_sync()
    out = run_through_stall(sync, 170, 200)
    fresh = [(f.frame_time_ns, f.samples[k]) for f in out for k in range(NUM_IMUS) if f.fresh[k]]
    misplaced = [(t, s.seq) for t, s in fresh if abs(t - (T0 + s.seq * P)) > SLOP]
    assert not misplaced, f"{len(misplaced)} samples in frames far from their time, first {misplaced[:3]}"
    assert sync.late_dropped > 0 and sync.clock_offsets_ns()[0] == T0


def test_a_device_clock_restart_is_followed():
    """The glove's IMUs restart after 0.5 s (their clocks step back to 0): the offset follows at once."""
    sync = make_sync()
    out = run(sync, stream(50))
    restarted = [ImuSample(k, (n - 50) * P + k * 1_234_567, T0 + n * P + k * 20_000, n, np.array([1.0, k, n, 0.0]))
                 for n in range(50, 70) for k in range(NUM_IMUS)]  # fmt: skip
    out += run(sync, restarted, end_ns=T0 + 71 * P)
    assert len(out) == 70 and all(abs(f.frame_time_ns - (T0 + n * P)) < SLOP for n, f in enumerate(out))
    assert all(f.fresh.all() for f in out) and sync.late_dropped == 0
    assert sync.clock_offsets_ns()[0] == T0 + 50 * P


def test_late_sample_is_counted_for_its_imu_and_its_frame_was_stale():
    sync = make_sync()
    samples = stream(10)
    late = samples.pop(16 * 3 + 7)  # IMU 7's sample of frame 3 ...
    frames = run(sync, samples[: 16 * 6])
    frames += sync.flush(T0 + 6 * P)
    frames += run(sync, [ImuSample(7, late.device_time_ns, T0 + 6 * P, late.seq, late.quat)])  # ... comes 30 ms late
    frames += run(sync, samples[16 * 6 :])
    f3 = next(f for f in frames if f.seq == 3)
    assert not f3.fresh[7] and f3.fresh.sum() == 15
    assert sync.late_per_imu[7] == 1 and sync.late_per_imu.sum() == 1


def test_subset_of_imus_and_unexpected_index():
    sync = make_sync(imus=[0, 4, 9])
    samples = [sample(k, n) for n in range(6) for k in (0, 4, 9)]
    frames = run(sync, samples[:9] + [sample(5, 2)] + samples[9:])
    assert sync.rejected == 1
    assert len(frames) == 6
    for f in frames:
        assert f.fresh[[0, 4, 9]].all() and f.fresh.sum() == 3
        assert all(f.samples[k] is None for k in range(NUM_IMUS) if k not in (0, 4, 9))
    assert sync.stale_imu_slots == 0


def test_closest_sample_wins_when_an_imu_sends_twice():
    sync = make_sync()
    samples = stream(4)
    extra = sample(6, 2, host=T0 + 2 * P + 3_000_000, dev_skew=5)  # farther from frame 2 than the regular one
    frames = run(sync, samples[: 16 * 2 + 8] + [extra] + samples[16 * 2 + 8 :])
    assert sync.superseded == 1
    assert frames[2].samples[6].device_time_ns == samples[16 * 2 + 6].device_time_ns


def test_clock_offset_estimate_is_host_minus_device_floor():
    sync = make_sync()
    frames = run(sync, stream(20))
    offsets = sync.clock_offsets_ns()
    for k in range(NUM_IMUS):
        assert offsets[k] == T0 + k * 20_000 - k * 1_234_567
    assert frames[-1].clock_offset_ns == offsets[0]


@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(rate_hz=0), "rate_hz"),
        (dict(slop_ns=6_000_000), "slop_ns"),
        (dict(slop_ns=0), "slop_ns"),
        (dict(stale_limit_ns=0), "stale_limit_ns"),
        (dict(imus=[3, 16]), "imus"),
    ],
)
def test_bad_arguments_are_named(kw, word):
    with pytest.raises(ValueError, match=word):
        make_sync(**kw)


def test_stale_age_is_never_negative_for_a_late_delivered_sample():
    from fsglove_sdk.datamodel import ImuSample
    from fsglove_sdk.sync import ImuSynchronizer

    period = 10_000_000
    sync = ImuSynchronizer(100, 4_000_000, 200_000_000, "right", "g")
    frames = []
    for tick in range(30):
        for k in range(16):
            if k == 5 and tick == 20:
                continue  # lost
            host = tick * period + (25_000_000 if (k == 5 and tick == 19) else 0)  # tick 19 of IMU 5 arrives 25 ms late
            frames += sync.push(ImuSample(k, tick * period, host, tick, np.array([1.0, 0, 0, 0])))
    assert frames
    assert all((f.age_ns[f.fresh] == 0).all() and (f.age_ns[~f.fresh] >= -1).all() for f in frames)
    assert any(not f.fresh[5] for f in frames)


def test_recurring_reader_stalls_raise_the_wait_instead_of_losing_data():
    """Every 10th tick the reader stalls 25 ms, then delivers its backlog at once (a busy host).

    The first stall costs data (its frames are past their deadline: gaps, late samples); the
    wait then follows the delivery delay, so the later stalls cost latency only.
    """
    sync = make_sync()
    stall = 25_000_000
    deliveries = []
    for n in range(100):
        first = n - n % 10
        at = T0 + first * P + stall if n % 10 < 3 else T0 + n * P
        deliveries += [(at + k, sample(k, n, host=at + k)) for k in range(NUM_IMUS)]
    deliveries.sort(key=lambda d: d[0])
    frames, i = [], 0
    for now in range(T0, T0 + 101 * P, 1_000_000):
        while i < len(deliveries) and deliveries[i][0] <= now:
            frames += sync.push(deliveries[i][1])
            i += 1
        frames += sync.flush(now)
    after_first = [f for f in frames if f.seq >= 20]
    seqs = [f.seq for f in after_first]
    assert seqs == list(range(20, 20 + len(seqs))) and len(seqs) >= 75, seqs  # no gap after the first stall
    assert all(f.fresh.all() for f in after_first)
    assert sync.late_dropped > 0  # the first stall, before the wait had grown
    assert SLOP + stall // 2 <= sync.wait_ns <= SLOP + sync.max_latency_ns
    times = [f.frame_time_ns for f in frames]
    assert all(b > a for a, b in zip(times, times[1:]))


def test_backlogs_read_port_after_port_after_a_stop_lose_nothing():
    """The process is stopped 300 ms (longer than the stale limit) with no flush, then its ports'
    backlogs are read one port after the other: the first port's backlog must not declare the
    others gone (they were only not read yet), and no IMU may be shut out of the frames after it."""
    sync = make_sync(latency_ns=150_000_000)
    out = run(sync, stream(20))
    stop_end = T0 + 50 * P
    backlog = [sample(k, n, host=stop_end + k * 100_000 + n * 1000) for k in range(NUM_IMUS) for n in range(20, 50)]
    out += run(sync, backlog)
    out += run(sync, stream(120)[50 * NUM_IMUS :], T0 + 130 * P)
    assert [f.seq for f in out] == list(range(120))
    assert all(f.fresh.all() for f in out), [int(f.fresh.sum()) for f in out]
    assert sync.late_dropped == 0 and sync.stale_imu_slots == 0


def test_an_imu_that_stops_while_the_others_stream_stops_holding_frames_after_the_stale_limit():
    """The receipt clock that keeps a not-yet-read port live runs with the others' receipts: an IMU
    that really went silent is let go after the stale limit, as before."""
    sync = make_sync(latency_ns=150_000_000)
    samples = [s for s in stream(100) if not (s.imu == 3 and s.seq >= 30)]
    out = run(sync, samples)
    # Frames close on their own (not at a deadline) once IMU 3's silence passed the stale limit.
    assert len(out) >= 100 - 30 - STALE // P - 3
    assert all(f.fresh.sum() == NUM_IMUS - 1 for f in out[30 + STALE // P + 2 :])


def test_a_port_that_delivers_ever_later_than_its_deadlines_does_not_hold_the_frames():
    """IMU 5's delivery steps up by 300 ms and stays there (its samples come after their frames'
    deadlines): once it has been late for the stale limit, the frames close as soon as the other
    fifteen are in, as they did before the receipt clock, not a deadline later."""
    sync = make_sync(max_latency_ns=50_000_000)
    samples = [sample(k, n, host=T0 + n * P + k * 20_000 + (300_000_000 if k == 5 and n >= 50 else 0))
               for n in range(150) for k in range(NUM_IMUS)]  # fmt: skip
    samples.sort(key=lambda s: s.host_time_ns)
    closed = []
    for s in samples:
        closed += [(f, s.host_time_ns) for f in sync.push(s)]
    after = [(f, at) for f, at in closed if f.frame_time_ns >= T0 + (50 + STALE // P + 10) * P]
    assert len(after) >= 150 - 50 - STALE // P - 10 - 1
    assert all(at - f.frame_time_ns < SLOP + P for f, at in after), max(at - f.frame_time_ns for f, at in after)
    assert all(not f.fresh[5] and f.fresh.sum() == NUM_IMUS - 1 for f, _ in after)
