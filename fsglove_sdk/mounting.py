"""Nominal geometry of the glove: how the IMU worlds and IMU bodies sit relative to the model.

* IMU world (each HI229's): gravity-aligned, z up, heading from its magnetometer.
* Model world: the MANO model frame's world; +y is up (DESIGN §3: the back of a
  palm-down hand is +y).
* IMU body: FLU (forward, left, up). Each IMU rides on the back of its link with
  forward pointing distally along the link and up away from the back of the hand.

Calibration estimates the deviations from these nominal values (per-IMU heading,
installation error); the simulator draws its errors around them.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.datamodel import HandSide

MODEL_R_IMUWORLD_NOMINAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Rotation from an IMU world (z up) to the model world (y up) at zero heading offset."""


def nominal_link_R_imu(hand: HandSide | str) -> np.ndarray:
    """``(3, 3)`` rotation from the IMU body (FLU) to its link frame for a well-mounted IMU.

    Right hand: forward = model −x (fingers), up = +y (back of hand), left = +z (thumb side).
    Left hand (x-mirror): forward = +x, up = +y, left = −z.
    """
    if HandSide.parse(hand) is HandSide.RIGHT:
        forward, up = np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    else:
        forward, up = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    left = np.cross(up, forward)
    return np.stack([forward, left, up], axis=1)


def heading_rotation(heading_rad: np.ndarray | float) -> np.ndarray:
    """``(..., 3, 3)`` rotation about an IMU world's vertical (z) by ``heading_rad``."""
    h = np.asarray(heading_rad, dtype=float)
    c, s = np.cos(h), np.sin(h)
    z, o = np.zeros_like(h), np.ones_like(h)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def model_R_imuworld(heading_rad: np.ndarray | float) -> np.ndarray:
    """World alignment ``A_i = A_nominal · Rz(heading_i)``, ``(..., 3, 3)``."""
    return MODEL_R_IMUWORLD_NOMINAL @ heading_rotation(heading_rad)
