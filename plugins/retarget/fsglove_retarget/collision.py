"""Pads against the other fingers: the collision pairs of a robot hand, from its own geometry, as a mink limit.

A finger's pad (``robot.PAD_GEOM``) may touch another finger's pad in a pinch,
which the aperture task and ``aperture.PadContactLimit`` govern (thumb–finger
pads). Everything else a pad meets on another finger — the thumb's pad swinging
across the ring finger's links, a long finger's pad pressed into its neighbour —
is interpenetration the hardware cannot do, and so is the thumb's distal phalanx
pushed through a long finger's middle phalanges to bring the pads together.
``finger_collision_pairs`` lists those geom pairs (pad × every colliding geom of
another finger, the pad pairs not already governed, and the thumb's last two links
× each long finger's middle two); ``FingerCollisionLimit`` bounds their distances
in the IK step.
"""

from __future__ import annotations

from collections.abc import Iterable

import mink
import mujoco
import numpy as np
from mink.limits.collision_avoidance_limit import compute_contact_normal_jacobian
from mink.limits.limit import Constraint

from fsglove_retarget.robot import RobotHand, finger_chain


def finger_bodies(hand: RobotHand) -> dict[int, str]:
    """MuJoCo body id → robot finger name, for every body between the palm and each finger's tip (palm excluded)."""
    return {body: name for name in hand.tip_sites for body in finger_chain(hand, name)}


def finger_collision_pairs(hand: RobotHand, governed: Iterable[tuple[str, str]] = ()) -> list[tuple[int, int]]:
    """Geom id pairs: each pad against every colliding geom of the other fingers (``(pad, other)``),
    and the thumb's last two links against each long finger's middle two (``(thumb link, finger link)``).

    ``governed`` names finger pairs whose two *pads* are left out (another constraint holds
    them, e.g. the thumb–finger apertures). Each unordered pair appears once. The links next to
    the pads are not paired with each other: pads in contact can bring them within their radii.
    """
    model = hand.model
    finger_of = finger_bodies(hand)
    pads = hand.pad_geoms
    skip = {frozenset(p) for p in governed}
    colliding = [g for g in range(model.ngeom) if (model.geom_contype[g] or model.geom_conaffinity[g]) and int(model.geom_bodyid[g]) in finger_of]
    pad_finger = {g: f for f, g in pads.items()}
    pairs: set[tuple[int, int]] = set()
    for finger, pad in pads.items():
        for g in colliding:
            other = finger_of[int(model.geom_bodyid[g])]
            if other == finger:
                continue
            if g in pad_finger and frozenset((finger, pad_finger[g])) in skip:
                continue
            pairs.add((min(pad, g), max(pad, g)) if g in pad_finger else (pad, g))
    if "thumb" in hand.tip_sites:
        thumb_links = set(finger_chain(hand, "thumb")[-3:-1])
        middle_links = {b for f in hand.tip_sites if f != "thumb" for b in finger_chain(hand, f)[1:3]}
        for a in (g for g in colliding if int(model.geom_bodyid[g]) in thumb_links):
            pairs.update((a, b) for b in colliding if int(model.geom_bodyid[b]) in middle_links)
    return sorted(pairs)


class FingerCollisionLimit(mink.Limit):
    """Non-penetration rows for ``finger_collision_pairs``: ``−∂d/∂q Δq ≤ gain · (d − min_distance_m)``.

    ``d`` is the signed surface distance (``mj_geomDistance``; negative: penetration depth), its
    gradient the contact normal on the two closest points' Jacobians, as mink's
    ``CollisionAvoidanceLimit``. Unlike that limit, a pair already interpenetrating gets a
    negative bound, so the step pushes it apart rather than only stopping it going deeper
    (one linearised step can overshoot a surface; the next one undoes it). Pairs whose
    bounding spheres are farther apart than ``detection_m`` are skipped before the distance query.

    Args:
        hand: The robot (its fingers need pads).
        governed: Finger pairs whose pads another constraint holds (left out).
        gain: Fraction of a pair's remaining distance one IK step may close, in (0, 1].
        min_distance_m: Distance kept between the surfaces, m.
        detection_m: Pairs farther apart than this give no row, m (it should exceed how far a pad
            can move in one IK step).
    """

    def __init__(self, hand: RobotHand, governed: Iterable[tuple[str, str]] = (), gain: float = 0.85,
                 min_distance_m: float = 0.0, detection_m: float = 0.02) -> None:  # fmt: skip
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"FingerCollisionLimit.gain must be in (0, 1], got {gain}")
        model = hand.model
        self.model = model
        self.pairs = finger_collision_pairs(hand, governed)
        self.gain = gain
        self.min_distance_m = min_distance_m
        self.detection_m = detection_m
        ids = np.array(self.pairs, dtype=int).reshape(-1, 2)
        self._a, self._b = ids[:, 0], ids[:, 1]
        self._reach = model.geom_rbound[self._a] + model.geom_rbound[self._b] + detection_m
        self._fromto = np.empty(6)
        self._normal = np.empty(3)
        self._jac = np.empty((2, 3, model.nv))

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> Constraint:
        del dt  # The rows bound a displacement.
        data = configuration.data
        G, h = [], []
        for k in self._near(data):
            a, b = int(self._a[k]), int(self._b[k])
            dist = mujoco.mj_geomDistance(self.model, data, a, b, self.detection_m, self._fromto)
            if dist >= self.detection_m:
                continue
            row = compute_contact_normal_jacobian(self.model, data, a, b, self._fromto, self._normal, self._jac[0], self._jac[1])
            # from→to flips when the geoms interpenetrate: the distance gradient is then −row.
            G.append(-row if dist >= 0.0 else row)
            h.append(self.gain * (dist - self.min_distance_m))
        if not G:
            return Constraint()
        return Constraint(G=np.array(G), h=np.array(h))

    def _near(self, data: mujoco.MjData) -> np.ndarray:
        """Indices of the pairs whose bounding spheres are within ``detection_m`` of each other."""
        diff = data.geom_xpos[self._a] - data.geom_xpos[self._b]
        return np.flatnonzero(np.einsum("ij,ij->i", diff, diff) <= self._reach * self._reach)

    def deepest_m(self, data: mujoco.MjData) -> float:
        """Smallest signed surface distance over the pairs near each other at ``data``'s kinematics, m
        (``detection_m`` when none is near): negative is the deepest interpenetration."""
        near = self._near(data)
        return min((mujoco.mj_geomDistance(self.model, data, int(self._a[k]), int(self._b[k]), self.detection_m, self._fromto) for k in near),
                   default=self.detection_m)  # fmt: skip

    def distances(self, data: mujoco.MjData, distmax: float = 0.05) -> np.ndarray:
        """``(len(pairs),)`` signed surface distance of every pair at ``data``'s kinematics, m (capped at ``distmax``)."""
        return np.array([mujoco.mj_geomDistance(self.model, data, a, b, distmax, self._fromto) for a, b in self.pairs])
