"""Stillness of the hand over a sliding window of glove frames.

A hold is still when every IMU's angular rate stays low and its orientation
spread over the window stays small. Both are read straight from the IMUs, so
stillness is known before any calibration exists.

Only fresh samples are judged: a stale slot repeats an older sample (its gyro from
whenever that was), which says nothing about the window. An IMU that has sent data but
too little fresh within the window (samples spanning less than half of it) is reported
``silent``: no evidence either way, which the session treats as "wait" (a hold neither
starts nor is rejected on it).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame
from fsglove_sdk.rotations import quat_angle


@dataclass(frozen=True)
class StillnessThresholds:
    """Limits for a still hand.

    Attributes:
        gyro_dps: Largest angular rate any IMU may show, deg/s.
        spread_deg: Largest orientation spread of any IMU over the window, degrees.
        window_s: Window length, s.
    """

    gyro_dps: float = 12.0
    spread_deg: float = 2.0
    window_s: float = 0.3


@dataclass(frozen=True)
class Stillness:
    """Stillness of the latest window.

    Attributes:
        still: True when every IMU's fresh samples are within the thresholds.
        score: 0 (moving fast) .. 1 (perfectly still): a meter for a UI.
        worst_imu: The IMU furthest beyond (or closest to) its limits.
        gyro_dps: ``(16,)`` peak angular rate per IMU over the window's fresh samples, deg/s.
        spread_deg: ``(16,)`` orientation spread per IMU over the window's fresh samples, degrees.
        silent: ``(16,)`` bool, IMUs that have sent data but whose fresh samples in the window
            span less than half of it (none at all, or only a stall's last few).
        judged: The window's frames span at least half of it (not so after a reset or a stall):
            only then can ``still`` and ``silent`` start a hold.
    """

    still: bool
    score: float
    worst_imu: int
    gyro_dps: np.ndarray
    spread_deg: np.ndarray
    silent: np.ndarray
    judged: bool


class StillnessDetector:
    """Keeps the last ``window_s`` of frames and rates their stillness."""

    def __init__(self, thresholds: StillnessThresholds | None = None) -> None:
        self.thresholds = thresholds or StillnessThresholds()
        self._frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self._has_data = np.zeros(NUM_IMUS, dtype=bool)

    def reset(self) -> None:
        self._frames.clear()

    @property
    def has_data(self) -> np.ndarray:
        """``(16,)`` bool, IMUs that have sent a fresh sample since the detector was made."""
        return self._has_data.copy()

    def update(self, frame: GloveFrame) -> Stillness:
        """Add a frame and rate the window's fresh samples."""
        fresh = np.array([bool(f) and s is not None for f, s in zip(frame.fresh, frame.samples)])
        quats = np.where(fresh[:, None], frame.quaternions(), np.nan)
        gyro = np.array([np.linalg.norm(s.gyro) if ok else np.nan for s, ok in zip(frame.samples, fresh)])
        self._has_data |= fresh
        self._frames.append((frame.frame_time_ns, quats, gyro))
        horizon = frame.frame_time_ns - int(self.thresholds.window_s * 1e9)
        while self._frames and self._frames[0][0] < horizon:
            self._frames.popleft()
        q = np.stack([f[1] for f in self._frames])
        g = np.stack([f[2] for f in self._frames])
        seen = ~np.isnan(g)
        # Evidence needs fresh samples across at least half the window: after a stall, one or two
        # samples say nothing about whether the hand held still.
        t = np.array([f[0] for f in self._frames])[:, None]
        span = np.where(seen, t, -1).max(axis=0) - np.where(seen, t, np.iinfo(np.int64).max).min(axis=0)
        silent = self._has_data & ~(seen.any(axis=0) & (span >= int(0.5 * self.thresholds.window_s * 1e9)))
        # Spread about each IMU's newest fresh orientation in the window.
        newest = q[np.where(seen.any(axis=0), seen.shape[0] - 1 - np.argmax(seen[::-1], axis=0), 0), np.arange(q.shape[1])]
        spread = np.rad2deg(np.nan_to_num(quat_angle(q, newest[None]), nan=0.0).max(axis=0))
        peak_gyro = np.nan_to_num(g, nan=0.0).max(axis=0)
        limits = self.thresholds
        ratio = np.maximum(peak_gyro / limits.gyro_dps, spread / limits.spread_deg)
        return Stillness(
            still=bool(ratio.max() <= 1.0),
            score=float(np.clip(1.5 - 0.5 * ratio.max(), 0.0, 1.0)),
            worst_imu=int(np.argmax(ratio)),
            gyro_dps=peak_gyro,
            spread_deg=spread,
            silent=silent,
            judged=bool(t[-1, 0] - t[0, 0] >= int(0.5 * self.thresholds.window_s * 1e9)),
        )

