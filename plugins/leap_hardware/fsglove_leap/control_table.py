"""The XC330 control-table registers the LEAP output uses, and their units.

Addresses and sizes are the XC330-M288-T's (the LEAP hand's servo); a test checks them against
the control-table file shipped in ``dynamixel-sdk``. Position: 4096 ticks a turn, tick 2048 at
π (the LEAP flat-hand home); current: 1 mA a unit; gains are raw register values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Register:
    """One control-table entry: byte address, size in bytes, signed or not, writable or not."""

    name: str
    address: int
    size: int
    signed: bool = False
    writable: bool = True


MODEL_NUMBER = Register("Model Number", 0, 2, writable=False)
FIRMWARE_VERSION = Register("Firmware Version", 6, 1, writable=False)
ID = Register("ID", 7, 1)
BAUD_RATE = Register("Baud Rate", 8, 1)
RETURN_DELAY_TIME = Register("Return Delay Time", 9, 1)
OPERATING_MODE = Register("Operating Mode", 11, 1)
CURRENT_LIMIT = Register("Current Limit", 38, 2)
MAX_POSITION_LIMIT = Register("Max Position Limit", 48, 4)
MIN_POSITION_LIMIT = Register("Min Position Limit", 52, 4)
TORQUE_ENABLE = Register("Torque Enable", 64, 1)
HARDWARE_ERROR_STATUS = Register("Hardware Error Status", 70, 1, writable=False)
POSITION_D_GAIN = Register("Position D Gain", 80, 2)
POSITION_I_GAIN = Register("Position I Gain", 82, 2)
POSITION_P_GAIN = Register("Position P Gain", 84, 2)
GOAL_CURRENT = Register("Goal Current", 102, 2, signed=True)
GOAL_POSITION = Register("Goal Position", 116, 4, signed=True)
PRESENT_CURRENT = Register("Present Current", 126, 2, signed=True, writable=False)
PRESENT_VELOCITY = Register("Present Velocity", 128, 4, signed=True, writable=False)
PRESENT_POSITION = Register("Present Position", 132, 4, signed=True, writable=False)

REGISTERS = (MODEL_NUMBER, FIRMWARE_VERSION, ID, BAUD_RATE, RETURN_DELAY_TIME, OPERATING_MODE, CURRENT_LIMIT,
             MAX_POSITION_LIMIT, MIN_POSITION_LIMIT, TORQUE_ENABLE, HARDWARE_ERROR_STATUS, POSITION_D_GAIN,
             POSITION_I_GAIN, POSITION_P_GAIN, GOAL_CURRENT, GOAL_POSITION, PRESENT_CURRENT, PRESENT_VELOCITY,
             PRESENT_POSITION)  # fmt: skip

CONTROL_TABLE_SIZE = 147
"""Bytes of the RAM/EEPROM image the simulated servo keeps (through Present Temperature)."""

XC330_M288_MODEL = 1240
OPERATING_MODE_CURRENT_POSITION = 5
"""Current-based position control: position loop whose output current is capped by Goal Current."""

TICKS_PER_RAD = 4096 / (2 * math.pi)
VELOCITY_UNIT_RAD_S = 0.229 * 2 * math.pi / 60
"""Present Velocity unit: 0.229 rev/min."""
CURRENT_UNIT_A = 1e-3

PRESENT_BLOCK = Register("Present Current..Position", PRESENT_CURRENT.address, PRESENT_POSITION.address + 4 - PRESENT_CURRENT.address)
"""Current, velocity and position in one contiguous read (126..135)."""


def rad_to_ticks(motor_rad: np.ndarray) -> np.ndarray:
    """Motor angle (rad, π = home) → Goal Position ticks (int64, rounded)."""
    return np.rint(np.asarray(motor_rad, dtype=float) * TICKS_PER_RAD).astype(np.int64)


def ticks_to_rad(ticks: np.ndarray) -> np.ndarray:
    """Present Position ticks → motor angle, rad."""
    return np.asarray(ticks, dtype=float) / TICKS_PER_RAD


def to_unsigned(value: int, size: int) -> int:
    """Two's-complement bytes of a signed register value, as an unsigned int of ``size`` bytes."""
    return int(value) & ((1 << (8 * size)) - 1)


def to_signed(value: int, size: int) -> int:
    """The signed value of an unsigned ``size``-byte register read."""
    bits = 8 * size
    value = int(value) & ((1 << bits) - 1)
    return value - (1 << bits) if value >> (bits - 1) else value
