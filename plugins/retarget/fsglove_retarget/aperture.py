"""Pinch aperture in the IK: thumb–finger pad gaps as a mink task and a non-penetration limit.

The gap of a pad pair is the distance between the two capsule segments minus
their radii (``pads.capsule_gap``), in the world frame of the mink
``Configuration``. Its derivative is the contact normal ``n`` (from the closest
point on the finger pad to the one on the thumb pad) applied to the difference of
the two closest points' translational Jacobians: ``d gap = nᵀ (J_thumb(p_a) −
J_finger(p_b)) dq`` (the closest points move along the segments, which leaves
the distance unchanged to first order). ``PadContactLimit`` bounds it from below.

The aperture itself is driven through the pads' distal cap centres (each pad's
``end``): a scalar gap task gets stuck where the two chains cannot move along the
contact normal, so ``PadApertureTask`` asks for a 3-D offset instead — the thumb's
cap centre at ``radii + gap`` in front of the finger's, along the finger pad's
palmar normal (taken once per frame). The two caps then touch, palmar side to
palmar side, exactly when the gap is zero.
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
from mink.limits.limit import Constraint

from fsglove_retarget.pads import closest_points_one_to_many
from fsglove_retarget.robot import RobotHand


CAPSULE_FROM_M = 0.002
"""Pad gap up to which ``PadApertureTask`` aims cap against cap (a touching pinch), m."""
CAPSULE_RAMP_M = 0.005
"""Pad gap over which it then moves to aiming at the pads' own gap, m."""


class PadPairs:
    """Gaps ``(P,)`` and their Jacobians ``(P, nv)`` of thumb–finger pad pairs, cached per configuration.

    Args:
        hand: The robot; ``thumb`` and each of ``fingers`` need a pad.
        thumb: The thumb's robot finger name.
        fingers: The fingers paired with the thumb, row order of the outputs.
    """

    def __init__(self, hand: RobotHand, thumb: str, fingers: list[str]) -> None:
        self.fingers = list(fingers)
        model = hand.model
        self._model = model
        geoms = [hand.pad_geoms[thumb]] + [hand.pad_geoms[f] for f in self.fingers]
        self._geoms = np.array(geoms)
        self._bodies = [int(model.geom_bodyid[g]) for g in geoms]
        self._half = model.geom_size[self._geoms, 1]
        self._radius = model.geom_size[self._geoms, 0]
        self._normal = np.array([hand.config.finger(f).pad.normal for f in self.fingers])
        self._jac = np.zeros((2, 3, model.nv))
        self._q: bytes | None = None
        P = len(self.fingers)
        self.radius = self._radius
        self.gap = np.zeros(P)
        self.jacobian = np.zeros((P, model.nv))
        self.cap_offset = np.zeros((P, 3))
        self.palmar = np.zeros((P, 3))
        self.thumb_cap_jacobian = np.zeros((3, model.nv))
        self.finger_cap_jacobian = np.zeros((P, 3, model.nv))

    def update(self, configuration: mink.Configuration) -> None:
        """Recompute gaps and Jacobians unless ``configuration.q`` is the one last seen."""
        data = configuration.data
        # Called by every task and limit of each IK iteration (~18 times a frame): a bytes
        # comparison is the cheapest exact check.
        q = data.qpos.tobytes()
        if q == self._q:
            return
        self._q = q
        axis = data.geom_xmat[self._geoms].reshape(-1, 3, 3)[:, :, 2] * self._half[:, None]
        center = data.geom_xpos[self._geoms]
        start, end = center - axis, center + axis
        pa, pb = closest_points_one_to_many(start[0], end[0], start[1:], end[1:])
        d = pa - pb
        dist = np.linalg.norm(d, axis=1)
        normal = d / np.maximum(dist, 1e-9)[:, None]
        self.gap = dist - self._radius[0] - self._radius[1:]
        self.cap_offset = end[0] - end[1:]
        self.palmar = np.einsum("pij,pj->pi", data.xmat[self._bodies[1:]].reshape(-1, 3, 3), self._normal)
        mujoco.mj_jac(self._model, data, self.thumb_cap_jacobian, None, end[0], self._bodies[0])
        for k in range(len(self.fingers)):
            mujoco.mj_jac(self._model, data, self._jac[0], None, pa[k], self._bodies[0])
            mujoco.mj_jac(self._model, data, self._jac[1], None, pb[k], self._bodies[k + 1])
            self.jacobian[k] = normal[k] @ (self._jac[0] - self._jac[1])
            mujoco.mj_jac(self._model, data, self.finger_cap_jacobian[k], None, end[k + 1], self._bodies[k + 1])


class PadApertureTask(mink.Task):
    """Hold pair ``index`` of ``pairs`` at a pad gap: the thumb's cap centre ``radii + gap`` m in front of the finger's.

    ``set_gap`` takes the direction from the current configuration (call it once per frame,
    before the IK iterations): the finger pad's palmar normal for a closed pinch, turning toward
    the current thumb-from-finger direction as the gap opens to ``open_m`` (an open hand keeps
    its thumb where it is and only sets the distance). The cost is per metre of cap-centre error.
    The task moves the finger's own joints by ``finger_share`` of their effect, fading to zero as
    the gap opens to ``open_m``: the fingers come to meet the thumb only to close a pinch and
    otherwise stay where the human put them.
    """

    def __init__(self, pairs: PadPairs, index: int, open_m: float = 0.03, finger_share: float = 1.0) -> None:
        super().__init__(cost=np.zeros(3), gain=1.0, lm_damping=0.0)
        self.pairs = pairs
        self.index = index
        self.open_m = open_m
        self.finger_share = finger_share
        self._share = finger_share
        self._target = np.zeros(3)

    def set_gap(self, configuration: mink.Configuration, gap_m: float, cost: float) -> None:
        """Aim at pad gap ``gap_m`` (≥ 0) along the finger pad's current palmar normal, with ``cost``."""
        self.pairs.update(configuration)
        gap = max(0.0, float(gap_m))
        offset = self.pairs.cap_offset[self.index]
        n = float(np.linalg.norm(offset))
        a = min(1.0, gap / self.open_m)
        direction = (1.0 - a) * self.pairs.palmar[self.index] + (a * offset / n if n > 1e-9 else 0.0)
        direction /= max(float(np.linalg.norm(direction)), 1e-9)
        # The pads' gap is between their closest points, which are the caps only when the pads
        # face each other: aim the caps apart by the current cap distance less the pads' gap
        # (radii at least), so the pads, not the caps, end ``gap`` apart. A closing pinch fades
        # this in from CAPSULE_FROM_M over CAPSULE_RAMP_M and keeps cap against cap at contact.
        radii = self.pairs.radius[0] + self.pairs.radius[self.index + 1]
        excess = max(radii, n - float(self.pairs.gap[self.index]))
        w = min(1.0, max(0.0, gap - CAPSULE_FROM_M) / CAPSULE_RAMP_M)
        self._target = (radii + w * (excess - radii) + gap) * direction
        self._share = self.finger_share * (1.0 - a)
        self.cost = np.full(3, float(cost))

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        self.pairs.update(configuration)
        return self.pairs.cap_offset[self.index] - self._target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        self.pairs.update(configuration)
        return self.pairs.thumb_cap_jacobian - self._share * self.pairs.finger_cap_jacobian[self.index]


class PadContactLimit(mink.Limit):
    """Keep every pad pair closer than ``activation_m`` from interpenetrating: ``−J Δq ≤ gain · gap``.

    The linearised next gap ``gap + J Δq`` stays at or above ``(1 − gain) · gap``: ``gain`` in
    (0, 1] is the fraction of the remaining gap one IK step may close; a pair already
    interpenetrating (gap < 0) is pushed apart.
    """

    def __init__(self, pairs: PadPairs, gain: float = 0.85, activation_m: float = 0.02) -> None:
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"PadContactLimit.gain must be in (0, 1], got {gain}")
        self.pairs = pairs
        self.gain = gain
        self.activation_m = activation_m

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        self.pairs.update(configuration)
        near = self.pairs.gap < self.activation_m
        if not near.any():
            return Constraint()
        return Constraint(G=-self.pairs.jacobian[near], h=self.gain * self.pairs.gap[near])
