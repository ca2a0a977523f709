"""NTP-style clock offset estimation between a client ("local") and a server ("remote").

One exchange gives four timestamps: ``t1`` local send, ``t2`` remote receive,
``t3`` remote transmit, ``t4`` local receive. With symmetric path delays the
offset ``local - remote`` is ``((t1 - t2) + (t4 - t3)) / 2`` and the round trip
``(t4 - t1) - (t3 - t2)``; asymmetry errs by at most half the round trip, so
exchanges with the smallest round trip are the trustworthy ones.

The estimator keeps a window of exchanges, selects the lowest-delay fraction,
and fits ``offset(t) = a + b (t - t_ref)`` through them with the Theil–Sen
estimator (median of pairwise slopes, median intercept), which tracks drift
and shrugs off the occasional bad point. With too short a time span it uses
the median offset and no drift.

``SlewedOffset`` applies such an estimate to a stream of remote times: a new
exchange can move the estimate by milliseconds at once (a busy host delays the
exchanges), and stepping the stream by that much would send its times back.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class ClockExchange:
    """One four-timestamp exchange, ns; ``t1``/``t4`` on the local clock, ``t2``/``t3`` on the remote."""

    t1: int
    t2: int
    t3: int
    t4: int

    @property
    def offset_ns(self) -> float:
        """``local - remote`` estimate from this exchange, ns."""
        return ((self.t1 - self.t2) + (self.t4 - self.t3)) / 2.0

    @property
    def delay_ns(self) -> int:
        """Round-trip network delay (server processing time excluded), ns."""
        return (self.t4 - self.t1) - (self.t3 - self.t2)


MAX_DRIFT = 1e-3
"""Largest drift the fit reports (1000 ppm): quartz clocks run within 100 ppm, an NTP-slewed one within 500."""


class ClockOffsetEstimator:
    """Robust offset and drift of the remote clock as seen from the local one.

    Args:
        window: Exchanges kept.
        best_fraction: Share of the window, lowest round trip first, used for the fit.
        min_points: Fewest selected exchanges used (when the window holds that many).
        min_drift_span_ns: Local-time span of the selected exchanges needed before drift is fitted.
    """

    def __init__(
        self,
        window: int = 64,
        best_fraction: float = 0.25,
        min_points: int = 4,
        min_drift_span_ns: int = 5_000_000_000,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0.0 < best_fraction <= 1.0:
            raise ValueError(f"best_fraction must be in (0, 1], got {best_fraction}")
        self._window: deque[ClockExchange] = deque(maxlen=window)
        self._best_fraction = best_fraction
        self._min_points = max(1, min_points)
        self._min_span = min_drift_span_ns
        self._a = 0.0
        self._b = 0.0
        self._t_ref = 0
        self.rejected = 0
        """Exchanges refused as impossible (negative round trip or remote time running backwards)."""

    @property
    def ready(self) -> bool:
        """True once at least one exchange was accepted."""
        return bool(self._window)

    @property
    def samples(self) -> int:
        return len(self._window)

    def add(self, t1: int, t2: int, t3: int, t4: int) -> bool:
        """Record one exchange; returns False (and counts it) when the timestamps are impossible."""
        ex = ClockExchange(int(t1), int(t2), int(t3), int(t4))
        if ex.t4 < ex.t1 or ex.t3 < ex.t2 or ex.delay_ns < 0:
            self.rejected += 1
            return False
        self._window.append(ex)
        self._refit()
        return True

    def offset_at(self, local_ns: int) -> int:
        """Estimated ``local - remote`` offset at local time ``local_ns``, ns (0 before any exchange)."""
        return int(round(self._a + self._b * (local_ns - self._t_ref)))

    def to_local(self, remote_ns: int, local_now_ns: int) -> int:
        """Remote time ``remote_ns`` on the local clock, using the offset at ``local_now_ns``."""
        return remote_ns + self.offset_at(local_now_ns)

    @property
    def drift_ppm(self) -> float:
        """Rate of the offset, µs per s (positive: the remote clock runs slow)."""
        return self._b * 1e6

    @property
    def min_delay_ns(self) -> int:
        """Smallest round trip in the window, ns (0 before any exchange)."""
        return min((e.delay_ns for e in self._window), default=0)

    @property
    def error_bound_ns(self) -> int:
        """Half the smallest round trip: the worst offset error of the best exchange, ns."""
        return self.min_delay_ns // 2

    def _refit(self) -> None:
        exs = sorted(self._window, key=lambda e: e.delay_ns)
        n = min(len(exs), max(self._min_points, int(round(len(exs) * self._best_fraction))))
        best = exs[:n]
        t = np.array([e.t4 for e in best], dtype=np.float64)
        off = np.array([e.offset_ns for e in best], dtype=np.float64)
        self._t_ref = int(np.median(t))
        dt = t - self._t_ref
        if n >= 3 and dt.max() - dt.min() >= self._min_span:
            # Only pairs far apart in time carry a slope: two exchanges of the connect burst, ms
            # apart, turn 0.1 ms of noise into thousands of ppm, and when they are most of the
            # selected ones they decide the median (seen: -5073 ppm, 50 ms off 8 s later).
            i, j = np.triu_indices(n, k=1)
            keep = np.abs(dt[j] - dt[i]) >= self._min_span / 4
            slopes = (off[j] - off[i])[keep] / (dt[j] - dt[i])[keep]
            drift = float(np.median(slopes)) if slopes.size else 0.0
            self._b = max(-MAX_DRIFT, min(MAX_DRIFT, drift))
        else:
            self._b = 0.0
        self._a = float(np.median(off - self._b * dt))


DEFAULT_MAX_SLEW = 0.02
"""Most the applied offset moves per unit of remote time elapsed: a 10-ms frame spacing shrinks to no less than 9.8 ms."""


class SlewedOffset:
    """An offset applied to increasing remote times without ever sending them back.

    The first target is applied at once; after that the applied offset moves toward
    each new target by at most ``max_slew`` times the remote time elapsed since the
    previous call, so mapped times keep their order and spacing to within ``max_slew``.
    Remote time stepping back (the remote restarted) starts over.

    Args:
        max_slew: Largest change of the applied offset per ns of remote time, in (0, 1).
    """

    def __init__(self, max_slew: float = DEFAULT_MAX_SLEW) -> None:
        if not 0.0 < max_slew < 1.0:
            raise ValueError(f"max_slew must be in (0, 1), got {max_slew}")
        self._max_slew = max_slew
        self._remote: int | None = None
        self._applied = 0

    @property
    def applied_ns(self) -> int:
        """The offset last applied, ns."""
        return self._applied

    def reset(self) -> None:
        """Take the next target at once (after a reconnect: the stream has a gap anyway)."""
        self._remote = None

    def apply(self, target_ns: int, remote_ns: int) -> int:
        """The offset to add to remote time ``remote_ns`` (ns), moving toward ``target_ns``."""
        last = self._remote
        if last is None or remote_ns < last:
            self._applied = int(target_ns)
        else:
            budget = int((remote_ns - last) * self._max_slew)
            self._applied += max(-budget, min(budget, int(target_ns) - self._applied))
        self._remote = remote_ns
        return self._applied


class OneWayOffsetEstimator:
    """``local - remote`` offset from one-way messages: the sliding-window minimum of ``local_receive - remote_send``.

    Without a reply path the network delay cannot be separated from the offset, so the
    estimate includes the smallest one-way delay in the window (on a LAN, well under a
    millisecond). The window lets it follow a remote clock that steps (NTP slews on the Pi).

    Args:
        window_ns: Local-time span the minimum is taken over, ns.
    """

    def __init__(self, window_ns: int = 10_000_000_000) -> None:
        self._window_ns = window_ns
        self._mins: deque[tuple[int, int]] = deque()  # (local time, value), values increasing

    @property
    def ready(self) -> bool:
        return bool(self._mins)

    def add(self, remote_ns: int, local_ns: int) -> int:
        """Record one message sent at ``remote_ns`` and received at ``local_ns``; returns the offset."""
        value = local_ns - remote_ns
        mins = self._mins
        while mins and mins[-1][1] >= value:
            mins.pop()
        mins.append((local_ns, value))
        while mins[0][0] < local_ns - self._window_ns:
            mins.popleft()
        return mins[0][1]

    @property
    def offset_ns(self) -> int:
        """Current estimate, ns (0 before any message)."""
        return self._mins[0][1] if self._mins else 0
