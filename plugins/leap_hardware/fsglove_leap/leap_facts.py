"""The LEAP hand as hardware: servo IDs, joint limits in motor angles, default settings.

Joint ``"k"`` of the LEAP URDF is driven by servo ID ``k`` (index 0–3, middle 4–7, ring 8–11,
thumb 12–15; per finger MCP side, MCP forward, PIP, DIP). Motor angle = URDF joint angle + π,
so the flat hand is 180° on every servo. The limits are the LEAP URDF's (MIT licence); the
safety layer keeps every goal inside them whatever the retargeter asks for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HARDWARE_OFFSET_RAD = math.pi
"""Motor angle = model joint angle + π."""

JOINT_NAMES = tuple(str(i) for i in range(16))
SERVO_IDS = tuple(range(16))

_LONG_FINGER = ((-1.047, 1.047), (-0.314, 2.23), (-0.506, 1.885), (-0.366, 2.042))
_MODEL_LIMITS = {
    "right": _LONG_FINGER * 3 + ((-0.349, 2.094), (-0.47, 2.443), (-1.20, 1.90), (-1.34, 1.88)),
    "left": _LONG_FINGER * 3 + ((-2.094, 0.349), (-2.443, 0.47), (-1.20, 1.90), (-1.34, 1.88)),
}
"""URDF joint limits (rad) of joints "0".."15" per hand."""

ROBOTS = {"leap_right": "right", "leap_left": "left"}


def robot_side(robot: str) -> str:
    """``"right"``/``"left"`` for a LEAP robot name; ``ValueError`` naming the known ones otherwise."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown LEAP robot {robot!r}; expected one of {', '.join(ROBOTS)}")
    return ROBOTS[robot]


def model_limits(robot: str) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)``, each ``(16,)``: joint limits in the model frame, rad, joint order "0".."15"."""
    table = np.array(_MODEL_LIMITS[robot_side(robot)], dtype=float)
    return table[:, 0].copy(), table[:, 1].copy()


def motor_limits(robot: str) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)``, each ``(16,)``: joint limits as motor angles (model + π), rad, by servo ID."""
    lower, upper = model_limits(robot)
    return lower + HARDWARE_OFFSET_RAD, upper + HARDWARE_OFFSET_RAD


@dataclass(frozen=True)
class ServoSettings:
    """What ``start`` writes to every servo.

    Attributes:
        current_limit_ma: Current Limit and Goal Current, mA (LEAP: ~350 lite, ~550 full motors).
        p_gain, i_gain, d_gain: Position loop gains, raw register values (LEAP: 600 / 0 / 200).
        return_delay: Return Delay Time register (0: answer at once).
    """

    current_limit_ma: int = 350
    p_gain: int = 600
    i_gain: int = 0
    d_gain: int = 200
    return_delay: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.current_limit_ma <= 910:
            raise ValueError(f"current_limit_ma must be in 1..910 mA (XC330), got {self.current_limit_ma}")
        for name in ("p_gain", "i_gain", "d_gain"):
            if not 0 <= getattr(self, name) <= 16383:
                raise ValueError(f"{name} must be in 0..16383, got {getattr(self, name)}")
