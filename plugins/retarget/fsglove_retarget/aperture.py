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

import math

import mink
import mujoco
import numpy as np
from mink.limits.limit import Constraint

from fsglove_retarget.robot import RobotHand


CAPSULE_FROM_M = 0.002
"""Pad gap up to which ``PadApertureTask`` aims cap against cap (a touching pinch), m."""
CAPSULE_RAMP_M = 0.005
"""Pad gap over which it then moves to aiming at the pads' own gap, m."""

_FAR_M = 10.0
"""``mj_geomDistance``'s search distance for the pad pairs: beyond any hand, so every gap is exact, m."""


class PadPairs:
    """Gaps ``(P,)`` and their Jacobians ``(P, nv)`` of thumb–finger pad pairs, cached per configuration.

    The gap and its two closest surface points come from MuJoCo's capsule–capsule distance
    (``mj_geomDistance``, exact for capsules: the ``pads.capsule_gap`` of the two pads).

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
        self._thumb_geom, self._finger_geoms = geoms[0], geoms[1:]
        self._bodies = [int(model.geom_bodyid[g]) for g in geoms]
        self._finger_bodies = self._bodies[1:]
        self._half = model.geom_size[self._geoms, 1]
        self._normal = np.array([hand.config.finger(f).pad.normal for f in self.fingers])
        P = len(self.fingers)
        self._fromto = np.zeros((P, 6))
        self._jac_thumb = np.zeros((P, 3, model.nv))
        self._jac_finger = np.zeros((P, 3, model.nv))
        self._q: bytes | None = None
        self._jacobians_q: bytes | None = None
        self.radius = model.geom_size[self._geoms, 0]
        self.gap = np.zeros(P)
        self.jacobian = np.zeros((P, model.nv))
        self.cap_offset = np.zeros((P, 3))
        self.palmar = np.zeros((P, 3))
        self.thumb_cap_jacobian = np.zeros((3, model.nv))
        self.finger_cap_jacobian = np.zeros((P, 3, model.nv))

    def update(self, configuration: mink.Configuration, with_jacobians: bool = True) -> None:
        """Recompute what ``configuration.q`` changed: the gaps, and with ``with_jacobians`` the
        cap offsets, palmar normals and all Jacobians (the gaps alone are three distance queries)."""
        data = configuration.data
        # Called by every task and limit of each IK iteration (~18 times a frame): a bytes
        # comparison is the cheapest exact check.
        q = data.qpos.tobytes()
        model, fromto = self._model, self._fromto
        if q != self._q:
            self._q = q
            self._jacobians_q = None
            for k, geom in enumerate(self._finger_geoms):
                self.gap[k] = mujoco.mj_geomDistance(model, data, self._thumb_geom, geom, _FAR_M, fromto[k])
        if not with_jacobians or self._jacobians_q == q:
            return
        self._jacobians_q = q
        thumb = self._bodies[0]
        # Each pad's segment runs along its geom's z axis (the third column of the row-major xmat);
        # its distal cap centre is half a length out.
        end = data.geom_xpos[self._geoms] + data.geom_xmat[self._geoms, 2::3] * self._half[:, None]
        self.cap_offset = end[0] - end[1:]
        self.palmar = np.einsum("pij,pj->pi", data.xmat[self._finger_bodies].reshape(-1, 3, 3), self._normal)
        mujoco.mj_jac(model, data, self.thumb_cap_jacobian, None, end[0], thumb)
        for k, body in enumerate(self._finger_bodies):
            mujoco.mj_jac(model, data, self._jac_thumb[k], None, fromto[k, :3], thumb)
            mujoco.mj_jac(model, data, self._jac_finger[k], None, fromto[k, 3:], body)
            mujoco.mj_jac(model, data, self.finger_cap_jacobian[k], None, end[k + 1], body)
        # The gap's gradient is the unit normal from the finger pad to the thumb pad on the two
        # closest points' Jacobians; from→to runs thumb → finger while apart and flips once they
        # interpenetrate.
        to_finger = fromto[:, 3:] - fromto[:, :3]
        length = np.sqrt(np.einsum("pi,pi->p", to_finger, to_finger))
        scale = np.where(self.gap >= 0.0, -1.0, 1.0) / np.maximum(length, 1e-12)
        self.jacobian = np.einsum("pi,pij->pj", to_finger * scale[:, None], self._jac_thumb - self._jac_finger)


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
        n = math.sqrt(float(offset @ offset))
        a = min(1.0, gap / self.open_m)
        direction = (1.0 - a) * self.pairs.palmar[self.index] + (a * offset / n if n > 1e-9 else 0.0)
        direction /= max(math.sqrt(float(direction @ direction)), 1e-9)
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
        self.pairs.update(configuration, with_jacobians=False)
        near = self.pairs.gap < self.activation_m
        if not near.any():
            return Constraint()
        self.pairs.update(configuration)
        return Constraint(G=-self.pairs.jacobian[near], h=self.gain * self.pairs.gap[near])
