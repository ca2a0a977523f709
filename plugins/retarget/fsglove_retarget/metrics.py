"""Robot-side retargeting metrics: what the commanded robot hand does, from its joint positions.

Every figure comes from forward kinematics of the commanded joints (MuJoCo on
the robot's model) and, for penetration, MuJoCo's contacts on that commanded
configuration; nothing here reads a retargeter's own diagnostics, so any system
(this plugin, dex-retargeting, a joint copy) is scored the same way.

Definitions (pairs are thumb–finger, gaps are surface to surface, m):

- *pad gap*: the signed gap between the two robot pad capsules (``pads``);
- *mapped human gap*: ``aperture_scale`` × the human thumb–finger pulp gap;
- ``aperture_err_mm``: mean |pad gap − mapped human gap| over pair-frames whose
  human gap is in ``APERTURE_RANGE_M`` (0–40 mm);
- ``pinch_success``: fraction of pair-frames with the human touching (gap ≤
  ``TOUCH_M``) whose pad gap is ≤ ``PINCH_SUCCESS_M`` (3 mm);
- ``false_close``: fraction of pair-frames with the human over ``OPEN_HUMAN_M``
  (25 mm) apart whose pad gap is < ``FALSE_CLOSE_M`` (10 mm);
- ``penetration_mm``: the deepest MuJoCo contact between a pad and a geom of
  another finger over all frames (0 when none interpenetrate);
- ``tip_err_mm``: mean distance of the robot tips from reference targets over
  every frame and finger the caller gives a finite target for (see
  ``MinkRetargeter.reference_targets`` for the documented target);
- *tip reach floor* (``tip_reach_floor``): the same distance for the joint positions
  nearest each target that the robot's joint limits allow (a converged IK on the tips
  alone: no pinch, posture or collision terms). A target outside the robot's workspace
  costs every system this much; what a system scores above it is its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mink
import mujoco
import numpy as np

from fsglove_retarget.collision import finger_bodies
from fsglove_retarget.ik import DiffIK, TipPositionTask
from fsglove_retarget.pads import capsule_gap
from fsglove_retarget.robot import RobotHand, pad_segments

APERTURE_RANGE_M = (0.0, 0.040)
TOUCH_M = 0.002
PINCH_SUCCESS_M = 0.003
OPEN_HUMAN_M = 0.025
FALSE_CLOSE_M = 0.010
GAP_BINS_M = (0.0, 0.002, 0.005, 0.010, 0.015, 0.020, 0.025, 0.030, 0.040)
"""Human gap bins of the pad-gap curve, m."""


def commanded_kinematics(hand: RobotHand, positions: np.ndarray, pinch_fingers: Sequence[str]) -> dict[str, np.ndarray]:
    """FK and contacts of ``(N, J)`` commanded positions (``hand.joint_names`` order, rad).

    Returns ``tips`` ``(N, F, 3)`` (``hand.tip_sites`` order, robot root frame, m), ``pad_gap``
    ``(N, P)`` thumb–finger pad gaps for ``pinch_fingers`` (m, negative: interpenetrating) and
    ``penetration`` ``(N,)`` deepest pad-to-other-finger MuJoCo contact, m (≥ 0).
    """
    q = np.atleast_2d(np.asarray(positions, dtype=float))
    if q.ndim != 2 or q.shape[1] != len(hand.joint_names):
        raise ValueError(f"positions: expected (N, {len(hand.joint_names)}) in {hand.joint_names} order, got {q.shape}")
    missing = [f for f in ("thumb", *pinch_fingers) if f not in hand.pad_geoms]
    if missing:
        raise ValueError(f"robot {hand.config.name!r}: fingers {missing} have no pad (config key fingers.<name>.pad)")
    model = hand.model
    data = mujoco.MjData(model)
    finger_of = finger_bodies(hand)
    pad_body = {int(model.geom_bodyid[g]): f for f, g in hand.pad_geoms.items()}
    pad_ids = set(hand.pad_geoms.values())
    names = list(hand.tip_sites)
    tips = np.empty((len(q), len(names), 3))
    gaps = np.empty((len(q), len(pinch_fingers)))
    depth = np.zeros(len(q))
    for i, row in enumerate(q):
        if not np.isfinite(row).all():
            tips[i], gaps[i], depth[i] = np.nan, np.nan, np.nan
            continue
        data.qpos[:] = hand.qpos_from_named(row)
        mujoco.mj_fwdPosition(model, data)
        tips[i] = data.site_xpos[[hand.tip_sites[n] for n in names]]
        seg = pad_segments(hand, data)
        t0, t1, tr = seg["thumb"]
        for k, f in enumerate(pinch_fingers):
            f0, f1, fr = seg[f]
            gaps[i, k] = capsule_gap(t0, t1, tr, f0, f1, fr)
        for c in data.contact[: data.ncon]:
            if c.geom1 not in pad_ids and c.geom2 not in pad_ids:
                continue
            a, b = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
            fa, fb = pad_body.get(a, finger_of.get(a)), pad_body.get(b, finger_of.get(b))
            if fa is not None and fb is not None and fa != fb:
                depth[i] = max(depth[i], -float(c.dist))
    return {"tips": tips, "pad_gap": gaps, "penetration": depth}


FLOOR_ITERATIONS = 30
"""IK iterations per frame of ``tip_reach_floor`` (warm started from the frame before)."""


def tip_reach_floor(hand: RobotHand, targets_m: np.ndarray, iterations: int = FLOOR_ITERATIONS) -> np.ndarray:
    """``(N, F)`` distance of each reference target from the nearest tip the joint limits allow, m.

    ``targets_m`` ``(N, F, 3)``: robot root frame, ``hand.tip_sites`` order, m; a NaN target gives
    NaN. Each frame runs up to ``iterations`` steps of a differential IK on the finite targets,
    joint limits only, from the previous frame's solution (the first from ``hand.neutral``), and
    again from ``hand.neutral`` where a target is left over 0.1 mm away; each finger keeps the
    nearer (the fingers are separate chains from the palm). A local optimum, so an upper bound
    on the true floor.
    """
    t = np.asarray(targets_m, dtype=float)
    names = list(hand.tip_sites)
    if t.ndim != 3 or t.shape[1:] != (len(names), 3):
        raise ValueError(f"targets_m: expected (N, {len(names)}, 3) ({names} order), got {t.shape}")
    model = hand.model
    conf = mink.Configuration(model)
    tips = TipPositionTask(model, [hand.tip_sites[n] for n in names])
    ik = DiffIK(model, limit_gain=1.0, max_step=np.full(model.nv, 0.5), damping=1e-6)
    mimic = [mink.EqualityConstraintTask(model, cost=1.0)] if model.neq > 0 else []
    neutral = hand.qpos_from_named(hand.neutral)

    def solve(start: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        conf.update(start)
        for _ in range(iterations):
            dq = ik.step(conf, [tips], equalities=mimic)
            conf.update(conf.data.qpos + dq)
            if np.abs(dq).max() < 1e-6:
                break
        return conf.data.qpos.copy(), np.linalg.norm(conf.data.site_xpos[tips.sites] - target, axis=1)

    out = np.full(t.shape[:2], np.nan)
    q = neutral
    for i, frame in enumerate(t):
        finite = np.isfinite(frame).all(axis=1)
        if not finite.any():
            continue
        target = np.where(finite[:, None], frame, 0.0)
        tips.target[:] = target
        tips.set_costs(finite.astype(float))
        q, d = solve(q, target)
        if d[finite].max() > 1e-4:
            # A redundant finger can follow its targets into a joint limit on the wrong branch:
            # start again from the neutral pose and keep, per finger, the nearer.
            q_n, d_n = solve(neutral, target)
            if d_n[finite].sum() < d[finite].sum():
                q = q_n
            d = np.minimum(d, d_n)
        out[i, finite] = d[finite]
    return out


def robot_metrics(
    hand: RobotHand,
    positions: np.ndarray,
    human_gap_m: np.ndarray,
    pinch_fingers: Sequence[str] = ("index", "middle", "ring"),
    targets_m: np.ndarray | None = None,
    aperture_scale: float = 1.0,
) -> dict[str, Any]:
    """Robot-side metrics of a commanded trajectory (module docstring for the definitions).

    Args:
        hand: The robot (``load_robot``; its fingers need pads).
        positions: ``(N, J)`` commanded joint positions, ``hand.joint_names`` order, rad.
        human_gap_m: ``(N, P)`` human thumb–finger pulp gaps (surface to surface) for ``pinch_fingers``, m.
        pinch_fingers: The robot fingers paired with the thumb, column order of ``human_gap_m``.
        targets_m: ``(N, F, 3)`` reference tip targets in the robot root frame (``hand.tip_sites``
            order), m; NaN rows or entries are not scored; None skips the tip error.
        aperture_scale: Robot pad gap per metre of human pulp gap.

    Returns:
        ``tip_err_mm``, ``pinch_success``, ``false_close``, ``aperture_err_mm``, ``penetration_mm``
        (floats; NaN where no frame qualifies), ``penetrating_frames`` (fraction over 1 mm),
        the counts ``n_touch``, ``n_open``, ``n_aperture``, and ``gap_curve``: rows
        ``(human lo mm, human hi mm, median robot pad gap mm, pair-frames)`` over ``GAP_BINS_M``.
    """
    q = np.atleast_2d(np.asarray(positions, dtype=float))
    human = np.asarray(human_gap_m, dtype=float).reshape(len(q), -1)
    if human.shape[1] != len(pinch_fingers):
        raise ValueError(f"human_gap_m: expected (N, {len(pinch_fingers)}) for {list(pinch_fingers)}, got {np.shape(human_gap_m)}")
    kin = commanded_kinematics(hand, q, pinch_fingers)
    robot = kin["pad_gap"]
    ok = np.isfinite(human) & np.isfinite(robot)

    def fraction(mask: np.ndarray, hit: np.ndarray) -> float:
        return float(hit[mask].mean()) if mask.any() else float("nan")

    touch = ok & (human <= TOUCH_M)
    open_ = ok & (human > OPEN_HUMAN_M)
    band = ok & (human >= APERTURE_RANGE_M[0]) & (human <= APERTURE_RANGE_M[1])
    err = np.abs(robot - aperture_scale * human)
    tip_err = float("nan")
    if targets_m is not None:
        t = np.asarray(targets_m, dtype=float)
        if t.shape != kin["tips"].shape:
            raise ValueError(f"targets_m: expected {kin['tips'].shape} ({list(hand.tip_sites)} order), got {t.shape}")
        d = np.linalg.norm(kin["tips"] - t, axis=-1)
        tip_err = float(np.nanmean(d) * 1e3) if np.isfinite(d).any() else float("nan")
    curve = []
    for lo, hi in zip(GAP_BINS_M[:-1], GAP_BINS_M[1:]):
        m = ok & (human >= lo) & (human < hi)
        curve.append((lo * 1e3, hi * 1e3, float(np.median(robot[m]) * 1e3) if m.any() else float("nan"), int(m.sum())))
    pen = kin["penetration"][np.isfinite(kin["penetration"])]
    return {
        "tip_err_mm": tip_err,
        "pinch_success": fraction(touch, robot <= PINCH_SUCCESS_M),
        "false_close": fraction(open_, robot < FALSE_CLOSE_M),
        "aperture_err_mm": float(err[band].mean() * 1e3) if band.any() else float("nan"),
        "penetration_mm": float(pen.max() * 1e3) if pen.size else float("nan"),
        "penetrating_frames": float((pen > 1e-3).mean()) if pen.size else float("nan"),
        "n_touch": int(touch.sum()),
        "n_open": int(open_.sum()),
        "n_aperture": int(band.sum()),
        "gap_curve": curve,
    }
