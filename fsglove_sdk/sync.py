"""Group the 16 IMU streams into fixed-rate glove frames (approximate-time policy).

The policy follows ROS ``message_filters`` ApproximateTime, adapted to a glove
whose IMUs all run at the same nominal rate:

* Frames lie on a grid of the IMU period on the **host** clock. Host receive
  time is the key because the 16 HI229 clocks are independent free-running
  crystals: their timestamps share neither an epoch nor a rate, so only the
  host clock puts all IMUs on one time axis.
* The device clock still sharpens the key: per IMU, a running minimum of
  ``host - device`` (the transport-latency floor) maps each device timestamp
  onto the host clock, so a reader thread that was scheduled late does not move
  its sample in time. The key is ``device + offset``, never later than receipt.
* A sample joins the frame whose grid time is nearest, if it lies within
  ``slop`` of it; among several samples of one IMU the nearest wins.
* A frame is emitted as soon as every live IMU has contributed. A newer
  complete frame releases the older ones (a port delivers in order, so what
  they lack was lost). Otherwise a frame waits until ``flush(now)`` finds its
  deadline ``frame time + slop + wait`` passed; call ``flush`` periodically.
  ``wait`` is ``latency`` or, when samples are delivered later than that (a busy
  host delays the reader threads), the recent worst delivery delay, capped at
  ``max_latency``: a persistent delay costs latency, not data.
* An IMU with no sample in a frame is marked not fresh and carries its last
  value and age; once that age passes ``stale_limit`` its status is MISSING,
  and it no longer holds frames back. Silence is judged on the receipt clock
  too: an IMU still holds frames back while less than ``stale_limit`` of
  receipts (any IMU's, each gap between them counted as at most two periods)
  passed since its own last one in time for its frame. After a stall of the
  reader the ports' backlogs arrive one after another; without this, the first
  port's backlog would run ahead of the others, declare them gone and close its
  frames without them. A late sample's time still counts as the IMU's last seen.
* The grid phase follows the mean arrival phase of all samples (a first-order
  loop, faster while far off), so host/device rate mismatch does not walk the
  grid off the samples and a grid anchored on a delayed first sample recovers.
* Duplicates (same IMU, same device timestamp) and samples older than an
  already emitted frame are dropped and counted; reordering among the frames
  still pending is harmless.

The time contract (what every consumer may rely on, DESIGN §12):

* Frame times increase strictly. A re-anchored grid starts after the last emitted
  frame; a sample keyed at or before it is late (dropped, counted per IMU).
* A grid slot that no sample reached is not emitted: it becomes part of a
  ``SyncGap`` (start, end, frames) instead of a frame of repeated stale values.
  Frame ``seq`` counts grid slots, so the slots a gap skipped show as a jump in
  ``seq`` downstream as well.
* An IMU is stale in a frame iff no sample of it was there by the frame's deadline;
  a sample that comes after the deadline of its frame is counted in ``late_per_imu``.

When every IMU has been silent for ``stale_limit`` the grid pauses and re-anchors
on the next sample.

Two ways in, one policy: ``push(ImuSample)`` / ``flush`` return ``GloveFrame``s;
``push_item`` / ``flush_packed`` take a raw HI229 IMUSOL item and return
``PackedFrame``s, which hold the items as they came off the wire (the glove
server's path: no per-sample numpy arrays or sample objects, one frame's arrays
built at once when a consumer asks for them). One synchronizer is fed one way.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuSample, ImuStatus
from fsglove_sdk.protocol.hi229 import IMUSOL_DTYPE

PHASE_GAIN = 0.1
"""Fraction of the mean arrival offset applied to the grid phase at each frame."""

ACQUIRE_GAIN = 0.5
"""The same, while the grid is more than half the slop off the samples."""

_DUP_HISTORY = 4
"""Device timestamps remembered per IMU for duplicate detection."""

_OFFSET_LEAK_DIV = 100
"""The clock-offset estimate rises by 1/100 of the time elapsed: twice the 0.5 % rate error an IMU clock may have."""

MAX_GAPS = 1000
"""Gap events kept (the oldest go first); ``gap_frames`` counts them all."""


@dataclass(frozen=True)
class SyncGap:
    """Consecutive grid slots that no sample reached: a stall, not data.

    Attributes:
        start_ns / end_ns: Times of the first and last skipped slot, host clock, ns.
        frames: Slots skipped.
        first_seq: ``seq`` the first skipped slot would have had.
    """

    start_ns: int
    end_ns: int
    frames: int
    first_seq: int


Entry = tuple
"""One sample inside the synchronizer: ``(host_time_ns, device_time_ns, seq, payload, status)``;
``payload`` is the ``ImuSample`` given to ``push`` or the raw IMUSOL item given to ``push_item``."""

_STALE = int(ImuStatus.STALE)
_FULL_MASK = (1 << NUM_IMUS) - 1
_MISSING = int(ImuStatus.MISSING)


@dataclass(slots=True)
class PackedFrame:
    """A glove frame as the synchronizer closes it: one entry per IMU, arrays built on demand.

    Attributes:
        frame_time_ns / seq / clock_offset_ns / hand / glove_id: As in ``GloveFrame``.
        entries: ``NUM_IMUS`` items; IMU ``k``'s sample as an ``Entry``
            ``(host_time_ns, device_time_ns, seq, payload, status)``, or ``None`` (never seen).
            A payload is an ``ImuSample`` (``push``) or a raw 76-byte HI229 IMUSOL item
            (``push_item``: float32 acc g, gyro deg/s, mag µT, euler deg, quat w,x,y,z).
        status: ``NUM_IMUS`` bytes, ``ImuStatus`` bits of each IMU in this frame.
        fresh: Bit ``k`` set where IMU ``k``'s sample arrived for this frame.
        age_ns: ``NUM_IMUS`` ints, frame time minus the sample's host time, ns; -1 never seen.
    """

    frame_time_ns: int
    seq: int
    clock_offset_ns: int
    hand: HandSide
    glove_id: str
    entries: list
    status: bytes
    fresh: int
    age_ns: list

    def to_glove_frame(self) -> GloveFrame:
        """The public ``GloveFrame`` (float64 arrays, one ``ImuSample`` per IMU seen)."""
        entries = self.entries
        status = self.status
        fresh_bits = self.fresh
        samples: list[ImuSample | None] = [None] * NUM_IMUS
        raw = [k for k, e in enumerate(entries) if e is not None and type(e[3]) is bytes]
        if raw:
            data = np.frombuffer(b"".join(entries[k][3] for k in raw), IMUSOL_DTYPE)["data"].astype(np.float64)
            for row, k in zip(data, raw):
                host, dev, seq, _, _ = entries[k]
                samples[k] = ImuSample(k, dev, host, seq, row[12:16], row[0:3], row[3:6], row[6:9], status[k])
        for k, e in enumerate(entries):
            if e is None or samples[k] is not None:
                continue
            s = e[3]
            if fresh_bits >> k & 1:
                samples[k] = s
            else:
                samples[k] = ImuSample(s.imu, s.device_time_ns, s.host_time_ns, s.seq, s.quat, s.acc, s.gyro, s.mag, status[k])
        return GloveFrame(
            frame_time_ns=self.frame_time_ns,
            samples=samples,
            fresh=np.array([fresh_bits >> k & 1 for k in range(NUM_IMUS)], dtype=bool),
            age_ns=np.array(self.age_ns, dtype=np.int64),
            hand=self.hand,
            glove_id=self.glove_id,
            seq=self.seq,
            clock_offset_ns=self.clock_offset_ns,
        )


class _Pending:
    """A frame on the grid that has not been emitted yet."""

    __slots__ = ("slots", "dist", "have", "needed")

    def __init__(self, needed: int) -> None:
        self.needed = needed
        self.slots: list[Entry | None] = [None] * NUM_IMUS
        self.dist: list[int] = [0] * NUM_IMUS
        self.have = 0


class ImuSynchronizer:
    """Approximate-time synchronizer of per-IMU samples into ``GloveFrame``s. Pure logic, no threads.

    Args:
        rate_hz: Nominal IMU rate, Hz; frames are emitted at this rate.
        slop_ns: Largest distance between a sample's host time and its frame's time, ns
            (at most half the period, so every sample belongs to at most one frame).
        stale_limit_ns: Age past which a held value is MISSING rather than STALE, ns.
        hand: Hand the glove is on (copied to frames).
        glove_id: Glove id (copied to frames).
        latency_ns: Least extra wait past ``frame time + slop`` before emitting an incomplete frame, ns.
        max_latency_ns: Most that wait grows to while samples are delivered late, ns.
        imus: IMU indices that are expected (those with a port); default all 16.
    """

    def __init__(
        self,
        rate_hz: float,
        slop_ns: int,
        stale_limit_ns: int,
        hand: HandSide | str = HandSide.RIGHT,
        glove_id: str = "glove",
        *,
        latency_ns: int = 2_000_000,
        max_latency_ns: int = 50_000_000,
        imus: "list[int] | tuple[int, ...] | None" = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        period = int(round(1e9 / rate_hz))
        if not 0 < slop_ns <= period // 2:
            raise ValueError(f"slop_ns must be in (0, {period // 2}] (half the period), got {slop_ns}")
        if stale_limit_ns <= 0 or latency_ns < 0:
            raise ValueError(f"stale_limit_ns must be > 0 and latency_ns >= 0, got {stale_limit_ns}, {latency_ns}")
        expected = tuple(range(NUM_IMUS)) if imus is None else tuple(sorted(set(imus)))
        for k in expected:
            if not 0 <= k < NUM_IMUS:
                raise ValueError(f"imus: index {k} outside 0..{NUM_IMUS - 1}")
        self.period_ns = period
        self.slop_ns = int(slop_ns)
        self.stale_limit_ns = int(stale_limit_ns)
        self.latency_ns = int(latency_ns)
        self.max_latency_ns = max(int(max_latency_ns), self.latency_ns)
        self.hand = HandSide.parse(hand)
        self.glove_id = glove_id
        self.imus = expected

        self.frames_emitted = 0
        self.samples_in = 0
        self.duplicates = 0
        self.late_dropped = 0
        self.stale_imu_slots = 0
        self.outside_slop = 0
        self.superseded = 0
        self.rejected = 0
        self.gap_frames = 0
        self.late_per_imu = np.zeros(NUM_IMUS, dtype=np.int64)
        """Per IMU, samples that came after their frame's deadline (dropped; the frame had it stale)."""
        self.gaps: deque[SyncGap] = deque(maxlen=MAX_GAPS)
        """Recent stalls, oldest first."""

        self._half = period // 2
        self._horizon = self.stale_limit_ns + period + self.slop_ns + self.max_latency_ns
        self._delivery = 0
        self._delivery_leak = max(1, period // 256)
        self._acquire_ns = self.slop_ns / 2
        self._phase_sum = 0
        self._phase_n = 0
        self._anchored = False
        self._next_idx = 0
        self._next_time = 0
        self._seq = 0
        self._last_closed: int | None = None
        self._start_ns = 0
        self._last_any = 0
        self._pending: dict[int, _Pending] = {}
        self._last_seen: list[int | None] = [None] * NUM_IMUS
        self._held: list[Entry | None] = [None] * NUM_IMUS
        self._loose: list[Entry | None] = [None] * NUM_IMUS
        self._recent_dev: list[deque[int]] = [deque(maxlen=_DUP_HISTORY) for _ in range(NUM_IMUS)]
        self._offset: list[int | None] = [None] * NUM_IMUS
        self._last_dev: list[int] = [0] * NUM_IMUS
        # Receipt clock: host time less the part of each gap between two receipts past two periods
        # (a stall of the reader, not silence of the IMUs); per IMU, its time at the IMU's last receipt
        # and at its last receipt in time for its frame.
        self._rx_host = 0
        self._rx_skipped = 0
        self._rx_gap_cap = 2 * period
        self._last_rx: list[int] = [0] * NUM_IMUS
        self._live_rx: list[int] = [0] * NUM_IMUS
        self._expected_set = frozenset(expected)
        # Every IMU expected: frames where all are fresh (nearly all of them) take a short path.
        self._all16 = len(expected) == NUM_IMUS

    def counters(self) -> dict[str, int]:
        """All counters by name."""
        return {
            "frames_emitted": self.frames_emitted,
            "samples_in": self.samples_in,
            "duplicates": self.duplicates,
            "late_dropped": self.late_dropped,
            "stale_imu_slots": self.stale_imu_slots,
            "outside_slop": self.outside_slop,
            "superseded": self.superseded,
            "rejected": self.rejected,
            "gap_frames": self.gap_frames,
        }

    @property
    def wait_ns(self) -> int:
        """What an incomplete frame currently waits past its time: slop plus the (adaptive) latency, ns."""
        return self.slop_ns + min(max(self.latency_ns, self._delivery), self.max_latency_ns)

    def clock_offsets_ns(self) -> list[int | None]:
        """Per IMU, the estimated ``host - device`` clock offset, ns (``None`` until seen)."""
        return list(self._offset)

    def push(self, sample: ImuSample) -> list[GloveFrame]:
        """Add one sample; return the frames it completed or made due (oldest first)."""
        out: list[PackedFrame] = []
        dev = sample.device_time_ns
        self._push(sample.imu, dev, (sample.host_time_ns, dev, sample.seq, sample, int(sample.status)), out)
        return [f.to_glove_frame() for f in out]

    def push_item(self, k: int, device_time_ns: int, host_time_ns: int, seq: int, item: bytes) -> list[PackedFrame]:
        """Add IMU ``k``'s sample given as its raw 76-byte IMUSOL ``item``; return the frames it closed.

        ``device_time_ns`` is the item's unwrapped timestamp, ``host_time_ns`` its receive
        time, ``seq`` its per-port sequence number; the item must carry a finite quaternion.
        """
        out: list[PackedFrame] = []
        self._push(k, device_time_ns, (host_time_ns, device_time_ns, seq, item, 0), out)
        return out

    def flush(self, now_ns: int) -> list[GloveFrame]:
        """Emit the frames whose deadline is before ``now_ns`` (host clock, ns), oldest first."""
        return [f.to_glove_frame() for f in self.flush_packed(now_ns)]

    def flush_packed(self, now_ns: int) -> list[PackedFrame]:
        """``flush`` returning ``PackedFrame``s."""
        out: list[PackedFrame] = []
        if self._anchored:
            self._emit_due(now_ns, out)
        return out

    def _push(self, k: int, dev: int, entry: Entry, out: list[PackedFrame]) -> None:
        # The per-sample step of the glove server, written for few attribute lookups and calls.
        self.samples_in += 1
        if k not in self._expected_set:
            self.rejected += 1
            return
        recent = self._recent_dev[k]
        if dev in recent:
            self.duplicates += 1
            return
        host = entry[0]
        gap = host - self._rx_host
        if gap > 0:
            self._rx_host = host
            if gap > self._rx_gap_cap:
                self._rx_skipped += gap - self._rx_gap_cap
        rx = host - self._rx_skipped
        # Clock offset: a running minimum of host - device follows the transport-latency floor.
        # An upward leak of 1/_OFFSET_LEAK_DIV of the time elapsed on both clocks (the device's and
        # the receipt clock) lets it follow clock drift; a backlog delivered at once after a reader
        # stall elapses no receipt time, so its samples keep the offset the stream had. Device time
        # stepping back further than any sample could still be placed is a device clock restart. A
        # jump of the offset alone is not: after a stall the backlog's device times run on, and
        # re-keying it on its receipt would present seconds-old samples as fresh.
        off = host - dev
        est = self._offset[k]
        last_dev = self._last_dev[k]
        elapsed = min(dev - last_dev, rx - self._last_rx[k])
        self._last_dev[k] = dev
        self._last_rx[k] = rx
        if est is None or off < est or last_dev - dev > self._horizon:
            est = off
        else:
            if elapsed > 0:
                est += elapsed // _OFFSET_LEAK_DIV
            if est > off:
                est = off
        self._offset[k] = est
        key = dev + est
        # Delivery delay: receipt after the key (the latency floor). A decaying maximum of it
        # sets how long incomplete frames wait (wait_ns).
        delivery = self._delivery - self._delivery_leak
        if off - est > delivery:
            delivery = off - est
        self._delivery = delivery
        if self._anchored and key - self._next_time > self._horizon:
            # Nothing for longer than the stale limit and no flush() since: catch up, then re-anchor.
            self._emit_due(key, out)
        if not self._anchored:
            last = self._last_closed
            if last is not None and key <= last + self._half:
                # Delivered after a stall, for a time already emitted or declared a gap:
                # re-anchoring on it would step back in time.
                self._count_late(k)
                return
            self._anchor(key)

        period = self.period_ns
        d = key - self._next_time
        i = (d + self._half) // period
        dd = d - i * period
        # Every sample, in the window or not, tells where the grid should be.
        self._phase_sum += dd
        self._phase_n += 1
        # A late sample still shows where its IMU's stream is (it revives an IMU whose backlog came
        # after its frames closed), but only a sample in time for its frame keeps the IMU live on the
        # receipt clock: a port delivering ever later than its frames' deadlines must not hold them.
        seen = self._last_seen
        last = seen[k]
        if last is None or key > last:
            seen[k] = key
        if i < 0:
            self._count_late(k)
            return
        self._live_rx[k] = rx
        recent.append(dev)
        if key > self._last_any:
            self._last_any = key
        slop = self.slop_ns
        if dd > slop or dd < -slop:
            self.outside_slop += 1
            loose = self._loose[k]
            if loose is None or host > loose[0]:
                self._loose[k] = entry
            return

        idx = self._next_idx + i
        pending = self._pending
        frame = pending.get(idx)
        if frame is None:
            frame = pending[idx] = _Pending(self._needed_mask(self._next_time + i * period))
        bit = 1 << k
        have = frame.have
        if have & bit:
            adist = dd if dd >= 0 else -dd
            old = frame.dist[k]
            self.superseded += 1
            if adist >= (old if old >= 0 else -old):
                return
        else:
            have = frame.have = have | bit
        frame.slots[k] = entry
        frame.dist[k] = dd
        needed = frame.needed
        if have & needed == needed:
            self._emit_ready(idx, out)

    def next_deadline_ns(self) -> int | None:
        """Host time (ns) past which ``flush`` emits the oldest pending frame; ``None`` while the grid is paused.

        A caller that sleeps until this instant instead of a fixed period emits a frame that
        lacks an IMU as soon as the policy allows, not up to one period later.
        """
        return self._next_time + self.wait_ns if self._anchored else None

    def _count_late(self, k: int) -> None:
        self.late_dropped += 1
        self.late_per_imu[k] += 1

    def _anchor(self, h: int) -> None:
        last = self._last_closed
        if last is not None:
            # The slots since the last closed one were never emitted: number on as if they had been.
            self._seq += max(0, round((h - last) / self.period_ns) - 1)
        self._anchored = True
        self._next_time = h
        self._start_ns = h
        self._pending.clear()
        self._phase_sum = 0
        self._phase_n = 0

    def _emit_due(self, now: int, out: list[PackedFrame]) -> None:
        limit = self.stale_limit_ns + self.period_ns
        wait = self.wait_ns
        while self._anchored and self._next_time + wait < now:
            if self._next_idx not in self._pending and self._next_time - self._last_any > limit:
                # Every IMU is gone: pause the grid instead of producing empty frames.
                self._anchored = False
                return
            frame = self._emit_next()
            if frame is not None:
                out.append(frame)

    def _emit_ready(self, idx: int, out: list[PackedFrame]) -> None:
        """Frame ``idx`` is complete: emit it and every older frame.

        An IMU missing from an older frame either contributed to frame ``idx``
        (one port delivers in order, so the older sample was lost) or is no
        longer live; waiting longer cannot fill the gap.
        """
        while self._next_idx <= idx:
            frame = self._emit_next()
            if frame is not None:
                out.append(frame)

    def _needed_mask(self, t: int) -> int:
        """Bits of the expected IMUs still live at time ``t`` (those a frame waits for): a sample (late
        or not) keyed within the stale limit before ``t``, or one in time for its frame received within
        the stale limit of the receipt clock."""
        mask = 0
        startup = t - self._start_ns <= self.stale_limit_ns
        limit = self.stale_limit_ns
        seen = self._last_seen
        rx_since = self._rx_host - self._rx_skipped - limit
        rx_at = self._live_rx
        if self._all16 and (startup or (None not in seen and (t - min(seen) <= limit or min(rx_at) >= rx_since))):
            return _FULL_MASK
        for k in self.imus:
            last = seen[k]
            if startup or (last is not None and (t - last <= limit or rx_at[k] >= rx_since)):
                mask |= 1 << k
        return mask

    def _emit_next(self) -> PackedFrame | None:
        """Close the oldest grid slot: its frame, or ``None`` when no sample reached it (a gap)."""
        t = self._next_time
        pending = self._pending.pop(self._next_idx, None)
        seq = self._seq
        self._seq += 1
        self._next_idx += 1
        self._last_closed = t
        if pending is None or not pending.have:
            self._next_time = t + self.period_ns
            self._record_gap(t, seq)
            # Samples that missed every slot still say where the grid should be.
            self._follow_phase()
            return None
        have = pending.have
        slots = pending.slots
        held = self._held
        if have == _FULL_MASK:
            held[:] = slots
            frame = PackedFrame(t, seq, self._frame_offset(), self.hand, self.glove_id, slots,
                                bytes([e[4] for e in slots]), have, [0] * NUM_IMUS)  # fmt: skip
            return self._closed(frame)
        entries: list[Entry | None] = [None] * NUM_IMUS
        status = bytearray(NUM_IMUS)
        age = [-1] * NUM_IMUS
        loose = self._loose
        stale_limit = self.stale_limit_ns
        stale = 0
        for k in self.imus:
            if have >> k & 1:
                e = held[k] = entries[k] = slots[k]
                status[k] = e[4]
                age[k] = 0
                continue
            stale += 1
            last = held[k]
            cand = loose[k]
            if cand is not None and cand[0] <= t:
                if last is None or cand[0] > last[0]:
                    last = held[k] = cand
                loose[k] = None
            if last is None:
                continue
            # A held sample delivered late can carry a receive time after this frame's time;
            # it is then the newest value there is, so its age is 0, never negative.
            a = t - last[0]
            if a < 0:
                a = 0
            age[k] = a
            entries[k] = last
            status[k] = _MISSING if a > stale_limit else _STALE
        self.stale_imu_slots += stale
        frame = PackedFrame(t, seq, self._frame_offset(), self.hand, self.glove_id, entries, bytes(status), have, age)
        return self._closed(frame)

    def _closed(self, frame: PackedFrame) -> PackedFrame:
        """Count ``frame`` and move the grid on past it."""
        self.frames_emitted += 1
        self._next_time = frame.frame_time_ns + self.period_ns
        self._follow_phase()
        return frame

    def _follow_phase(self) -> None:
        """Move the next slot's time toward the mean arrival offset of the samples since the last slot."""
        if self._phase_n:
            error = self._phase_sum / self._phase_n
            # Small errors are jitter: follow slowly. An error past half the slop means the
            # grid is off the samples (a startup burst, a clock step): re-acquire fast.
            gain = PHASE_GAIN if -self._acquire_ns < error < self._acquire_ns else ACQUIRE_GAIN
            self._next_time += int(gain * error)
            self._phase_sum = 0
            self._phase_n = 0

    def _record_gap(self, t: int, seq: int) -> None:
        self.gap_frames += 1
        last = self.gaps[-1] if self.gaps else None
        if last is not None and last.first_seq + last.frames == seq:
            self.gaps[-1] = SyncGap(last.start_ns, t, last.frames + 1, last.first_seq)
        else:
            self.gaps.append(SyncGap(t, t, 1, seq))

    def _frame_offset(self) -> int:
        for k in self.imus:
            est = self._offset[k]
            if est is not None:
                return est
        return 0
