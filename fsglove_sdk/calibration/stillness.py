"""Stillness of the hand over a sliding window of glove frames.

A hold is still when every IMU's angular rate stays low and its orientation
spread over the window stays small. Both are read straight from the IMUs, so
stillness is known before any calibration exists.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import GloveFrame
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
        still: True when every IMU is within the thresholds.
        score: 0 (moving fast) .. 1 (perfectly still): a meter for a UI.
        worst_imu: The IMU furthest beyond (or closest to) its limits.
        gyro_dps: ``(16,)`` peak angular rate per IMU over the window, deg/s.
        spread_deg: ``(16,)`` orientation spread per IMU over the window, degrees.
    """

    still: bool
    score: float
    worst_imu: int
    gyro_dps: np.ndarray
    spread_deg: np.ndarray


class StillnessDetector:
    """Keeps the last ``window_s`` of frames and rates their stillness."""

    def __init__(self, thresholds: StillnessThresholds | None = None) -> None:
        self.thresholds = thresholds or StillnessThresholds()
        self._frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque()

    def reset(self) -> None:
        self._frames.clear()

    def update(self, frame: GloveFrame) -> Stillness:
        """Add a frame and rate the window (IMUs without a sample count as still)."""
        quats = frame.quaternions()
        gyro = np.linalg.norm(np.array([s.gyro if s is not None else (0.0, 0.0, 0.0) for s in frame.samples]), axis=1)
        self._frames.append((frame.frame_time_ns, quats, gyro))
        horizon = frame.frame_time_ns - int(self.thresholds.window_s * 1e9)
        while self._frames and self._frames[0][0] < horizon:
            self._frames.popleft()
        q = np.stack([f[1] for f in self._frames])
        g = np.stack([f[2] for f in self._frames])
        ref = q[-1]
        spread = np.rad2deg(np.nanmax(np.nan_to_num(quat_angle(q, ref[None]), nan=0.0), axis=0))
        peak_gyro = g.max(axis=0)
        t = self.thresholds
        ratio = np.maximum(peak_gyro / t.gyro_dps, spread / t.spread_deg)
        worst = int(np.argmax(ratio))
        return Stillness(
            still=bool(ratio.max() <= 1.0),
            score=float(np.clip(1.5 - 0.5 * ratio.max(), 0.0, 1.0)),
            worst_imu=worst,
            gyro_dps=peak_gyro,
            spread_deg=spread,
        )

