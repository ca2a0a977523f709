"""Running statistics of a glove-frame stream (what ``fsglove monitor`` and the demo show)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, ImuStatus


@dataclass
class StreamStats:
    """Counts over every frame passed to ``add``.

    Attributes:
        frames: Frames seen.
        stale: ``(16,)`` frames in which each IMU had no fresh sample.
        missing: ``(16,)`` frames in which each IMU was past the staleness limit.
        max_age_ns: ``(16,)`` largest sample age seen per IMU, ns.
        first_time_ns / last_time_ns: Frame-time span, ns.
    """

    frames: int = 0
    stale: np.ndarray = field(default_factory=lambda: np.zeros(NUM_IMUS, dtype=np.int64))
    missing: np.ndarray = field(default_factory=lambda: np.zeros(NUM_IMUS, dtype=np.int64))
    max_age_ns: np.ndarray = field(default_factory=lambda: np.zeros(NUM_IMUS, dtype=np.int64))
    first_time_ns: int = 0
    last_time_ns: int = 0

    def add(self, frame: GloveFrame) -> None:
        if self.frames == 0:
            self.first_time_ns = frame.frame_time_ns
        self.frames += 1
        self.last_time_ns = frame.frame_time_ns
        self.stale += ~frame.fresh
        for k, sample in enumerate(frame.samples):
            if sample is None or sample.status & ImuStatus.MISSING:
                self.missing[k] += 1
        np.maximum(self.max_age_ns, frame.age_ns, out=self.max_age_ns)

    @property
    def duration_s(self) -> float:
        return (self.last_time_ns - self.first_time_ns) / 1e9

    @property
    def frame_rate_hz(self) -> float:
        return (self.frames - 1) / self.duration_s if self.frames > 1 and self.duration_s > 0 else 0.0

    def stale_percent(self) -> np.ndarray:
        """``(16,)`` share of frames each IMU was stale in, %."""
        return 100.0 * self.stale / max(self.frames, 1)
