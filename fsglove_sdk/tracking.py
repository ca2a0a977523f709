"""Dorsal-tracker support in the core: health, opening by spec, interpolation and time alignment.

Clocks. A ``RigidBodyPose`` carries the tracker's own time and the host receive
time. Alignment maps one of them onto the glove's host clock with a constant
offset: ``glove_time = pose_time + offset_ns``. The offset comes from
configuration or from ``estimate_time_offset``, which correlates the dorsal
IMU's angular speed with the tracker body's (both bodies sit on the back of
the hand, so their angular speeds are the same signal).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import GloveFrame, RigidBodyPose, TrackerHealth
from fsglove_sdk.plugin_api import GROUP_TRACKERS, Tracker
from fsglove_sdk.registry import PluginError, load, split_spec
from fsglove_sdk.rotations import quat_conjugate, quat_multiply, quat_normalize, quat_slerp

CLOCKS = ("host", "tracker")
"""Which pose timestamp alignment uses: ``host_time_ns`` or ``tracker_time_ns``."""


class HealthCounter:
    """Thread-safe ``TrackerHealth`` bookkeeping shared by the tracker implementations."""

    def __init__(self, tracker: str, window: int = 240) -> None:
        self._lock = threading.Lock()
        self._health = TrackerHealth(tracker)
        self._frame_times: deque[int] = deque(maxlen=window)
        self._latencies: deque[int] = deque(maxlen=window)
        self._last_frame_number: int | None = None

    def frame(self, host_time_ns: int, frame_number: int | None = None) -> bool:
        """Count one tracker frame; False when ``frame_number`` repeats the previous one (skip it)."""
        with self._lock:
            h = self._health
            if frame_number is not None and self._last_frame_number is not None:
                step = frame_number - self._last_frame_number
                if step == 0:
                    h.duplicates += 1
                    return False
                if step > 1:
                    h.dropouts += step - 1
            if frame_number is not None:
                self._last_frame_number = frame_number
            h.frames += 1
            self._frame_times.append(host_time_ns)
            return True

    def pose(self, pose: RigidBodyPose, clocks_comparable: bool = False) -> None:
        with self._lock:
            self._health.poses += 1
            self._health.invalid += not pose.valid
            self._health.last_seen_ns = pose.host_time_ns
            if clocks_comparable:
                self._latencies.append(pose.host_time_ns - pose.tracker_time_ns)

    def bad(self, error: str) -> None:
        with self._lock:
            self._health.bad_packets += 1
            self._health.last_error = error

    def error(self, error: str) -> None:
        with self._lock:
            self._health.last_error = error

    def set_connected(self, connected: bool) -> None:
        with self._lock:
            self._health.connected = connected

    def snapshot(self) -> TrackerHealth:
        """A copy of the current health with the rate and latency computed."""
        with self._lock:
            h = self._health
            times = self._frame_times
            rate = (len(times) - 1) * 1e9 / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
            latency = float(np.mean(self._latencies)) / 1e6 if self._latencies else 0.0
            return TrackerHealth(
                h.tracker, h.connected, rate, h.frames, h.poses, h.invalid, h.dropouts, h.duplicates,
                h.bad_packets, latency, h.last_seen_ns, h.last_error,
            )  # fmt: skip


def parse_tracker_spec(spec: str) -> tuple[str, str]:
    """Split ``"natnet://host:1510"`` into ``("natnet", "//host:1510")`` and ``"replay:f.jsonl"`` likewise."""
    return split_spec(spec, "--tracker", "'natnet://127.0.0.1' or 'replay:poses.jsonl'")


def open_tracker(spec: str) -> Tracker:
    """A running ``Tracker`` for ``spec``: the plugin named before ``:`` built by its ``from_spec(rest)``.

    ``PluginError`` when no such tracker is installed or it cannot be built from a string;
    the plugin's own ``ValueError``/``OSError`` when the rest of the spec is wrong.
    """
    name, rest = parse_tracker_spec(spec)
    cls = load(GROUP_TRACKERS, name)
    try:
        return cls.from_spec(rest)
    except NotImplementedError as exc:
        raise PluginError(f"tracker {name!r}: {exc}") from None


def interpolate_poses(
    times_ns: np.ndarray, world_p_body: np.ndarray, world_q_body: np.ndarray, query_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at ``query_ns`` from samples at ``times_ns``: position linear, rotation slerp.

    Args:
        times_ns: ``(N,)`` strictly increasing sample times, ns.
        world_p_body: ``(N, 3)`` positions, m.
        world_q_body: ``(N, 4)`` orientations w,x,y,z.
        query_ns: ``(M,)`` times to evaluate, ns.

    Returns:
        ``(M, 3)`` positions, ``(M, 4)`` orientations and ``(M,)`` bool, True where the
        query lies within ``[times_ns[0], times_ns[-1]]``; outside it the nearest end
        sample is returned (never extrapolated).
    """
    times = np.asarray(times_ns, dtype=np.int64)
    query = np.asarray(query_ns, dtype=np.int64)
    if times.ndim != 1 or len(times) == 0:
        raise ValueError(f"interpolate_poses: need at least one sample, got times of shape {times.shape}")
    if np.any(np.diff(times) <= 0):
        raise ValueError("interpolate_poses: sample times must be strictly increasing")
    p = np.asarray(world_p_body, dtype=float)
    q = np.asarray(world_q_body, dtype=float)
    inside = (query >= times[0]) & (query <= times[-1])
    if len(times) == 1:
        return np.repeat(p[:1], len(query), 0), np.repeat(quat_normalize(q[:1]), len(query), 0), inside
    i = np.clip(np.searchsorted(times, query, side="right") - 1, 0, len(times) - 2)
    # Differences of int64 first: absolute ns times lose precision as float64 fractions.
    t = np.clip((query - times[i]).astype(float) / (times[i + 1] - times[i]).astype(float), 0.0, 1.0)
    position = p[i] + t[:, None] * (p[i + 1] - p[i])
    return position, quat_slerp(q[i], q[i + 1], t), inside


def interpolate_pose(before: RigidBodyPose, after: RigidBodyPose, time_ns: int, clock: str = "tracker") -> RigidBodyPose:
    """The pose between two samples of one body at ``time_ns`` on ``clock``'s timeline.

    Both output timestamps are interpolated alike; ``valid`` needs both samples valid.
    """
    _check_clock(clock)
    ta, tb = _pose_time(before, clock), _pose_time(after, clock)
    t = 0.0 if tb == ta else min(max((time_ns - ta) / (tb - ta), 0.0), 1.0)
    return RigidBodyPose(
        body=before.body,
        tracker_time_ns=before.tracker_time_ns + round(t * (after.tracker_time_ns - before.tracker_time_ns)),
        host_time_ns=before.host_time_ns + round(t * (after.host_time_ns - before.host_time_ns)),
        world_p_body=before.world_p_body + t * (after.world_p_body - before.world_p_body),
        world_q_body=quat_slerp(before.world_q_body, after.world_q_body, t),
        valid=before.valid and after.valid,
    )


def _check_clock(clock: str) -> None:
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")


def _pose_time(pose: RigidBodyPose, clock: str) -> int:
    return pose.host_time_ns if clock == "host" else pose.tracker_time_ns


class PoseBuffer:
    """Recent poses of one rigid body, looked up at glove-frame times.

    ``glove_time = pose_time + offset_ns`` where ``pose_time`` is the ``clock``
    timestamp. Thread-safe: a receiver thread adds, the hand stream reads.

    Args:
        body: The rigid body to keep (other bodies' poses are ignored).
        clock: ``"host"`` or ``"tracker"``.
        offset_ns: Tracker→glove offset on that clock, ns.
        capacity: Poses kept (at 240 Hz, 1024 is four seconds).
        max_gap_ns: Two samples further apart than this are not interpolated across (a dropout).
    """

    def __init__(self, body: str, clock: str = "host", offset_ns: int = 0, capacity: int = 1024,
                 max_gap_ns: int = 100_000_000) -> None:  # fmt: skip
        _check_clock(clock)
        self.body = body
        self.clock = clock
        self.offset_ns = int(offset_ns)
        self.max_gap_ns = int(max_gap_ns)
        self._poses: deque[RigidBodyPose] = deque(maxlen=capacity)
        self._cond = threading.Condition()

    def add(self, pose: RigidBodyPose) -> None:
        """Append a pose of ``body`` (out-of-order and repeated times are dropped)."""
        if pose.body != self.body:
            return
        with self._cond:
            if self._poses and _pose_time(pose, self.clock) <= _pose_time(self._poses[-1], self.clock):
                return
            self._poses.append(pose)
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._poses)

    def latest_time_ns(self) -> int | None:
        """Glove-clock time of the newest pose, ``None`` when empty."""
        with self._cond:
            return _pose_time(self._poses[-1], self.clock) + self.offset_ns if self._poses else None

    def at(self, glove_time_ns: int, timeout_s: float = 0.0, hold_s: float = 0.0) -> RigidBodyPose | None:
        """The body's pose at ``glove_time_ns``, interpolated; ``None`` if it cannot be known.

        Waits up to ``timeout_s`` for a pose at or after the requested time (the tracker
        may lag the glove). After the wait, a time at most ``hold_s`` past the newest pose
        gets the newest pose (a zero-order hold: the live path need not wait for a tracker
        that lags by a few ms). ``None`` when the time lies before the buffer, further after
        the newest pose, or inside a gap longer than ``max_gap_ns``. The returned pose's
        timestamps are on the pose clocks, not the glove clock.
        """
        target = glove_time_ns - self.offset_ns
        with self._cond:
            if timeout_s > 0:
                self._cond.wait_for(lambda: bool(self._poses) and _pose_time(self._poses[-1], self.clock) >= target,
                                    timeout_s)  # fmt: skip
            poses = self._poses
            if poses and 0 <= target - _pose_time(poses[-1], self.clock) <= hold_s * 1e9:
                return poses[-1]
            if not poses or target < _pose_time(poses[0], self.clock) or target > _pose_time(poses[-1], self.clock):
                return None
            lo, hi = 0, len(poses) - 1
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if _pose_time(poses[mid], self.clock) <= target:
                    lo = mid
                else:
                    hi = mid
            before, after = poses[lo], poses[hi]
        if _pose_time(after, self.clock) - _pose_time(before, self.clock) > self.max_gap_ns:
            return None
        return interpolate_pose(before, after, target, self.clock)


class PoseAligner:
    """Reads a tracker in a thread into a ``PoseBuffer`` so glove frames can ask for aligned poses.

    Args:
        tracker: A started tracker; closed by ``close``.
        body: Rigid body on the glove's dorsum; the first body seen if ``None``.
        clock, offset_ns, capacity, max_gap_ns: As for ``PoseBuffer``.
    """

    def __init__(self, tracker: Tracker, body: str | None = None, clock: str = "host", offset_ns: int = 0,
                 capacity: int = 1024, max_gap_ns: int = 100_000_000) -> None:  # fmt: skip
        self.tracker = tracker
        self._body = body
        self._settings = (clock, offset_ns, capacity, max_gap_ns)
        self._buffer: PoseBuffer | None = PoseBuffer(body, *self._settings) if body is not None else None
        self._ready = threading.Event()
        self.received: list[RigidBodyPose] = []
        """Every pose of the body so far (what the offset estimator consumes)."""
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="fsglove-pose-aligner", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for pose in self.tracker.poses():
                if self._buffer is None:
                    self._buffer = PoseBuffer(pose.body, *self._settings)
                if pose.body == self._buffer.body:
                    self.received.append(pose)
                    self._buffer.add(pose)
                    self._ready.set()
        except BaseException as exc:  # the reader must report, not vanish
            self.error = exc
        finally:
            self._ready.set()

    @property
    def buffer(self) -> PoseBuffer | None:
        return self._buffer

    def wait_ready(self, timeout_s: float) -> bool:
        """Block until the first pose of the body arrived; False on timeout."""
        return self._ready.wait(timeout_s) and self._buffer is not None and len(self._buffer) > 0

    @property
    def clock(self) -> str:
        """The clock poses are aligned on (``"host"`` or ``"tracker"``)."""
        return self._settings[0]

    @property
    def offset_ns(self) -> int:
        """The tracker→glove offset on that clock, ns (``glove_time = pose_time + offset_ns``)."""
        return self._settings[1]

    def set_offset(self, offset_ns: int) -> None:
        """Change the tracker→glove offset (e.g. after ``estimate_time_offset``)."""
        self._settings = (self._settings[0], int(offset_ns), *self._settings[2:])
        if self._buffer is not None:
            self._buffer.offset_ns = int(offset_ns)

    def pose_at(self, glove_time_ns: int, timeout_s: float = 0.0, hold_s: float = 0.0) -> RigidBodyPose | None:
        """The dorsal body's pose at a glove frame's time (see ``PoseBuffer.at``)."""
        buffer = self._buffer
        return None if buffer is None else buffer.at(glove_time_ns, timeout_s, hold_s)

    def close(self) -> None:
        """Close the tracker and join the reader. Idempotent."""
        self.tracker.close()
        self._thread.join(timeout=5.0)


def angular_speed_from_quats(times_ns: np.ndarray, quats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular speed between consecutive orientations, placed at the interval midpoints.

    Args:
        times_ns: ``(N,)`` increasing times, ns.
        quats: ``(N, 4)`` orientations w,x,y,z.

    Returns:
        ``(N-1,)`` midpoint times, ns, and ``(N-1,)`` speeds, rad/s.
    """
    times = np.asarray(times_ns, dtype=np.int64)
    q = quat_normalize(np.asarray(quats, dtype=float))
    dt = np.diff(times).astype(float) / 1e9
    if np.any(dt <= 0):
        raise ValueError("angular_speed_from_quats: times must be strictly increasing")
    rel = quat_multiply(quat_conjugate(q[:-1]), q[1:])
    angle = 2.0 * np.arctan2(np.linalg.norm(rel[:, 1:], axis=-1), np.abs(rel[:, 0]))
    return times[:-1] + np.diff(times) // 2, angle / dt


def tracker_angular_speed(poses: Sequence[RigidBodyPose], clock: str = "tracker") -> tuple[np.ndarray, np.ndarray]:
    """``angular_speed_from_quats`` of one body's valid poses on ``clock``'s timeline."""
    _check_clock(clock)
    valid = [p for p in poses if p.valid]
    if len(valid) < 2:
        raise ValueError(f"tracker_angular_speed: need at least 2 valid poses, got {len(valid)}")
    times = np.array([_pose_time(p, clock) for p in valid], dtype=np.int64)
    keep = np.concatenate([[True], np.diff(times) > 0])
    quats = np.array([p.world_q_body for p in valid])
    return angular_speed_from_quats(times[keep], quats[keep])


def dorsal_angular_speed(frames: Iterable[GloveFrame]) -> tuple[np.ndarray, np.ndarray]:
    """``|gyro|`` of IMU 0 (the dorsum) from glove frames, rad/s.

    A gyro reading is taken as the mean rate since the previous sample (as the
    simulator models it), so each value is placed at the midpoint between its frame
    time and the previous frame's, the same convention as ``angular_speed_from_quats``.
    Frames where IMU 0 is not fresh are skipped.

    Returns:
        ``(N,)`` times on the glove's host clock, ns, and ``(N,)`` speeds, rad/s.
    """
    times, speeds = [], []
    previous: int | None = None
    for frame in frames:
        sample = frame.samples[0]
        t = frame.frame_time_ns
        if sample is not None and frame.fresh[0] and previous is not None:
            times.append(previous + (t - previous) // 2)
            speeds.append(float(np.linalg.norm(np.deg2rad(sample.gyro))))
        previous = t
    return np.asarray(times, dtype=np.int64), np.asarray(speeds, dtype=float)


def _within_short_gaps(times: np.ndarray, at: np.ndarray, max_gap: float) -> np.ndarray:
    """Whether each of ``at`` (inside ``times``' span) lies between samples at most ``max_gap`` apart."""
    i = np.clip(np.searchsorted(times, at), 1, len(times) - 1)
    return times[i] - times[i - 1] <= max_gap


@dataclass(frozen=True)
class OffsetEstimate:
    """Result of ``estimate_time_offset``.

    Attributes:
        offset_ns: ``glove_time = tracker_time + offset_ns``.
        correlation: Normalised cross-correlation of the two speed signals at the offset (≤ 1).
        runner_up: Highest correlation of any other peak at least ``min_separation`` away.
        confidence: 0..1: ``correlation`` discounted by how close ``runner_up`` comes to it
            (periodic or still motion gives several near-equal peaks and little confidence).
        overlap_s: Length of signal the estimate rests on, s.
    """

    offset_ns: int
    correlation: float
    runner_up: float
    confidence: float
    overlap_s: float


def estimate_time_offset(
    glove_times_ns: np.ndarray,
    glove_speed: np.ndarray,
    tracker_times_ns: np.ndarray,
    tracker_speed: np.ndarray,
    max_offset_ns: int = 200_000_000,
    center_ns: int = 0,
    step_ns: int = 1_000_000,
    min_separation_ns: int = 40_000_000,
    max_gap_ns: int = 50_000_000,
) -> OffsetEstimate:
    """Tracker→glove time offset by cross-correlating angular-speed signals.

    Both signals are resampled on a ``step_ns`` grid of glove time; for each candidate
    offset in ``center_ns ± max_offset_ns`` the tracker signal is read at
    ``t − offset`` and correlated (Pearson) with the glove's over their overlap. The
    best integer step is refined by a parabola through its neighbours. Where either
    signal has a gap longer than ``max_gap_ns`` (a stall whose samples were dropped)
    the grid is left out rather than interpolated across: a straight line over a
    gap is a motion that never happened, and it pulls the peak off the true offset.

    Args:
        glove_times_ns: ``(N,)`` increasing glove-clock times, ns; glove_speed ``(N,)`` rad/s.
        tracker_times_ns: ``(M,)`` increasing tracker-clock times, ns; tracker_speed ``(M,)`` rad/s.
        max_offset_ns: Half-width of the search, ns.
        center_ns: Centre of the search (a prior offset), ns.
        step_ns: Grid step, ns.
        min_separation_ns: How far another peak must lie to count as ``runner_up``.
        max_gap_ns: Longest gap between samples of one signal that is interpolated across, ns.

    Raises:
        ValueError: When the signals overlap for less than one second at every offset.
    """
    gt = np.asarray(glove_times_ns, dtype=np.int64)
    gs = np.asarray(glove_speed, dtype=float)
    tt = np.asarray(tracker_times_ns, dtype=np.int64)
    ts = np.asarray(tracker_speed, dtype=float)
    if len(gt) != len(gs) or len(tt) != len(ts) or len(gt) < 3 or len(tt) < 3:
        raise ValueError(f"estimate_time_offset: need >= 3 matching times and speeds, got glove {len(gt)}/{len(gs)}, "
                         f"tracker {len(tt)}/{len(ts)}")  # fmt: skip
    origin = int(gt[0])
    grid = np.arange(0, int(gt[-1]) - origin, step_ns, dtype=np.int64)
    g_rel = (gt - origin).astype(float)
    glove = np.interp(grid.astype(float), g_rel, gs)
    glove_ok = _within_short_gaps(g_rel, grid.astype(float), max_gap_ns)
    lags = np.arange(-(max_offset_ns // step_ns), max_offset_ns // step_ns + 1, dtype=np.int64)
    candidates = int(center_ns) + lags * step_ns
    scores = np.full(len(lags), -np.inf)
    min_overlap = max(3, int(1e9 // step_ns))
    overlap_at = np.zeros(len(lags), dtype=np.int64)
    t_rel = (tt - origin).astype(float)
    for k, offset in enumerate(candidates):
        at = grid - offset
        inside = (at >= t_rel[0]) & (at <= t_rel[-1]) & glove_ok
        inside[inside] = _within_short_gaps(t_rel, at[inside].astype(float), max_gap_ns)
        n = int(np.count_nonzero(inside))
        if n < min_overlap:
            continue
        a = glove[inside]
        b = np.interp(at[inside].astype(float), t_rel, ts)
        a = a - a.mean()
        b = b - b.mean()
        denom = np.sqrt(np.dot(a, a) * np.dot(b, b))
        scores[k] = np.dot(a, b) / denom if denom > 0 else 0.0
        overlap_at[k] = n
    if not np.isfinite(scores).any():
        raise ValueError("estimate_time_offset: the glove and tracker signals overlap for less than 1 s at every "
                         f"offset in {center_ns / 1e6:+.0f} ± {max_offset_ns / 1e6:.0f} ms")  # fmt: skip
    best = int(np.argmax(scores))
    shift = 0.0
    if 0 < best < len(scores) - 1 and np.isfinite(scores[best - 1]) and np.isfinite(scores[best + 1]):
        y0, y1, y2 = scores[best - 1], scores[best], scores[best + 1]
        curvature = y0 - 2 * y1 + y2
        if curvature < 0:
            shift = 0.5 * (y0 - y2) / curvature
    far = np.abs(lags - lags[best]) * step_ns >= min_separation_ns
    finite = np.isfinite(scores)
    local_max = finite & np.concatenate([[True], scores[1:] >= scores[:-1]]) & np.concatenate([scores[:-1] >= scores[1:], [True]])
    others = scores[far & local_max]
    runner_up = float(others.max()) if len(others) else 0.0
    correlation = float(scores[best])
    confidence = max(0.0, correlation) * (1.0 - max(0.0, runner_up) / correlation) if correlation > 0 else 0.0
    return OffsetEstimate(
        offset_ns=int(round(candidates[best] + shift * step_ns)),
        correlation=correlation,
        runner_up=runner_up,
        confidence=float(np.clip(confidence, 0.0, 1.0)),
        overlap_s=float(overlap_at[best] * step_ns / 1e9),
    )
