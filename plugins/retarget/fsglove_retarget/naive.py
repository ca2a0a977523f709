"""The naive baseline: copy human joint angles onto robot joints with gains.

This is how the original FSGlove software drove robot hands; it ignores hand
proportions, so fingertips land wherever the robot's link lengths put them and
pinches rarely close. Kept for comparison in ``benchmarks/bench_retarget.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsglove_sdk.hand.anatomy import BEND, SPREAD, model_joint_frames, pose_to_anatomical
from fsglove_sdk.hand.model_data import HandModelData

from fsglove_retarget.robot import RobotHand

LEAP_JOINT_COPY = {
    "1": (1, BEND, 1.0), "0": (1, SPREAD, 1.0), "2": (2, BEND, 1.0), "3": (3, BEND, 1.0),
    "5": (4, BEND, 1.0), "4": (4, SPREAD, 1.0), "6": (5, BEND, 1.0), "7": (6, BEND, 1.0),
    "9": (10, BEND, 1.0), "8": (10, SPREAD, 1.0), "10": (11, BEND, 1.0), "11": (12, BEND, 1.0),
    "12": (13, SPREAD, 1.5), "13": (13, BEND, 1.5), "14": (14, BEND, 1.0), "15": (15, BEND, 1.0),
}  # fmt: skip
"""LEAP joint → (MANO joint, anatomical component, gain)."""


class JointCopyRetargeter:
    """Robot joint = gain × human anatomical angle (clipped into the limits)."""

    def __init__(self, hand: RobotHand, model: HandModelData, table: dict[str, tuple[int, int, float]] | None = None) -> None:
        self.hand = hand
        self.table = LEAP_JOINT_COPY if table is None else table
        self._frames = model_joint_frames(model)
        self._model_hand = model.hand
        missing = [n for n in hand.joint_names if n not in self.table]
        if missing:
            raise ValueError(f"joint-copy table has no entry for robot joints {missing}")

    def positions(self, frame: Any) -> np.ndarray:
        """``(J,)`` joint positions in ``hand.joint_names`` order for one ``HandFrame``."""
        angles = pose_to_anatomical(np.asarray(frame.pose, dtype=float), self._frames, self._model_hand)
        q = np.array([self.table[n][2] * angles[self.table[n][0], self.table[n][1]] for n in self.hand.joint_names])
        return np.clip(np.nan_to_num(q), self.hand.lower, self.hand.upper)
