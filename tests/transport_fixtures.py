"""A real in-process glove Source for transport tests: a thread emitting frames at a fixed rate.

Frame ``n`` carries, for IMU ``k``, a rotation of ``0.01 * (n + k)`` rad about z, so a
receiver can check every quaternion against the frame's sequence number.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth, ImuSample, ImuStatus
from fsglove_sdk.plugin_api import Source


def expected_quat(seq: int, imu: int) -> np.ndarray:
    """The w,x,y,z quaternion ``TickingSource`` puts on IMU ``imu`` of frame ``seq``."""
    half = 0.005 * (seq + imu)
    return np.array([np.cos(half), 0.0, 0.0, np.sin(half)])


def make_frame(seq: int, t_ns: int, glove_id: str = "test-glove", hand: HandSide = HandSide.RIGHT) -> GloveFrame:
    """Frame ``seq`` stamped ``t_ns``; IMU 15 is stale (last seen one period earlier)."""
    samples = []
    fresh = np.ones(NUM_IMUS, dtype=bool)
    age = np.zeros(NUM_IMUS, dtype=np.int64)
    for k in range(NUM_IMUS):
        samples.append(
            ImuSample(
                imu=k,
                device_time_ns=(seq * 10 + k) * 1_000_000,
                host_time_ns=t_ns,
                seq=seq,
                quat=expected_quat(seq, k),
                acc=np.array([0.0, 0.0, 1.0]),
                gyro=np.array([0.1 * k, 0.0, 0.0]),
                mag=np.array([20.0, 0.0, -40.0]),
            )
        )
    samples[15].status = ImuStatus.STALE
    samples[15].host_time_ns = t_ns - 10_000_000
    fresh[15] = False
    age[15] = 10_000_000
    return GloveFrame(t_ns, samples, fresh, age, hand, glove_id, seq, clock_offset_ns=123_000)


class TickingSource(Source):
    """Frames at ``rate_hz`` from a thread, stamped with ``clock``; ``count`` frames then ends (None = forever)."""

    name = "ticking"

    def __init__(
        self,
        rate_hz: float = 100.0,
        glove_id: str = "test-glove",
        hand: HandSide = HandSide.RIGHT,
        clock: Callable[[], int] = time.monotonic_ns,
        count: int | None = None,
    ) -> None:
        self.rate_hz = rate_hz
        self.glove_id = glove_id
        self.hand = hand
        self.clock = clock
        self.count = count
        self.emitted = 0
        self._queue: deque[GloveFrame] = deque(maxlen=1000)
        self._cond = threading.Condition()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        seq = 0
        while not self._closed.is_set() and (self.count is None or seq < self.count):
            frame = make_frame(seq, self.clock(), self.glove_id, self.hand)
            with self._cond:
                self._queue.append(frame)
                self.emitted += 1
                self._cond.notify()
            seq += 1
            next_t += period
            self._closed.wait(max(0.0, next_t - time.monotonic()))
        with self._cond:
            self._closed.set()
            self._cond.notify_all()

    def frames(self) -> Iterator[GloveFrame]:
        while True:
            with self._cond:
                while not self._queue and not self._closed.is_set():
                    self._cond.wait()
                if not self._queue:
                    return
                batch = list(self._queue)
                self._queue.clear()
            yield from batch

    def health(self) -> list[ImuHealth]:
        return [ImuHealth(imu=k, port=f"tick{k}", rate_hz=self.rate_hz, frames=self.emitted, connected=True) for k in range(NUM_IMUS)]

    def close(self) -> None:
        self._closed.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(2.0)
