"""The retargeter's own QP step against mink.solve_ik, and the pad–finger collision limit (real mink, real MuJoCo)."""

from __future__ import annotations

import mink
import numpy as np
import pytest

from fsglove_sdk.sim import MotionSpec, generate_motion

from fsglove_retarget.aperture import PadApertureTask, PadContactLimit, PadPairs
from fsglove_retarget.collision import FingerCollisionLimit, finger_bodies, finger_collision_pairs
from fsglove_retarget.config import leap_config
from fsglove_retarget.ik import DiffIK, JointPostureTask, TipPositionTask
from fsglove_retarget.metrics import commanded_kinematics, tip_reach_floor
from fsglove_retarget.pads import capsule_gap
from fsglove_retarget.retargeter import MinkRetargeter, RetargetOptions
from fsglove_retarget.robot import chain_points, load_robot, pad_segments, tip_positions
from fsglove_retarget.simulated import hand_frames


@pytest.fixture(scope="module")
def leap():
    return load_robot(leap_config("right"))


def _problem(leap, rng: np.random.Generator):
    model = leap.model
    conf = mink.Configuration(model)
    q = leap.qpos_from_named(rng.uniform(leap.lower, leap.upper))
    conf.update(q)
    sites = list(leap.tip_sites.values())
    tips = TipPositionTask(model, sites)
    # Targets a few cm away: some joints hit the step bound, some the joint limits.
    tips.target[:] = conf.data.site_xpos[sites] + rng.normal(0.0, 0.03, (len(sites), 3))
    tips.set_costs(rng.uniform(0.2, 1.0, len(sites)))
    posture = mink.PostureTask(model, cost=2e-3)
    posture.set_target(leap.qpos_from_named(leap.relaxed))
    return conf, [tips, posture]


@pytest.mark.parametrize("seed", range(6))
def test_step_is_the_qp_mink_solve_ik_poses(leap, seed: int) -> None:
    rng = np.random.default_rng(seed)
    conf, tasks = _problem(leap, rng)
    model = leap.model
    step = 0.05
    pairs = PadPairs(leap, "thumb", ["index", "middle", "ring"])
    contact = PadContactLimit(pairs, gain=0.85, activation_m=1.0)
    limits = [mink.ConfigurationLimit(model, gain=0.95), mink.VelocityLimit(model, {leap.model.joint(j).name: step for j in range(model.njnt)}), contact]
    reference = mink.solve_ik(conf, tasks, 1.0, "daqp", damping=1e-5, limits=limits)
    rows = contact.compute_qp_inequalities(conf, 1.0)
    dq = DiffIK(model, 0.95, np.full(model.nv, step), 1e-5).step(conf, tasks, rows.G, rows.h)
    np.testing.assert_allclose(dq, reference, atol=1e-7)
    assert np.isclose(np.abs(dq), step).any(), "the step bound is active in this problem"
    assert np.all(rows.G @ dq <= rows.h + 1e-9)


def test_joint_posture_task_is_minks_posture_task(leap) -> None:
    conf, (_, posture) = _problem(leap, np.random.default_rng(9))
    ours = JointPostureTask(leap.model, 2e-3)
    ours.set_target(posture.target_q)
    np.testing.assert_allclose(ours.compute_error(conf), posture.compute_error(conf), atol=1e-12)
    np.testing.assert_array_equal(ours.compute_jacobian(conf), posture.compute_jacobian(conf))
    np.testing.assert_allclose(ours.cost, posture.cost)


def test_step_keeps_joint_limits_and_reports_infeasible(leap) -> None:
    rng = np.random.default_rng(3)
    conf, tasks = _problem(leap, rng)
    ik = DiffIK(leap.model, 1.0, np.full(leap.model.nv, 10.0), 1e-5)
    moved = (conf.data.qpos + ik.step(conf, tasks))[leap.qpos_index]
    assert np.all(moved >= leap.lower - 1e-9) and np.all(moved <= leap.upper + 1e-9)
    # Two rows that cannot hold together: the solver says so instead of returning a step.
    G = np.zeros((2, leap.model.nv))
    G[0, 0], G[1, 0] = 1.0, -1.0
    with pytest.raises(mink.NoSolutionFound):
        ik.step(conf, tasks, G, np.array([-0.01, -0.01]))
    with pytest.raises(ValueError, match="limit_gain"):
        DiffIK(leap.model, 0.0, np.ones(leap.model.nv), 1e-5)


def test_pad_pairs_gaps_are_the_capsule_gaps_and_their_jacobians_the_gradients(leap) -> None:
    fingers = ["index", "middle", "ring"]
    pairs = PadPairs(leap, "thumb", fingers)
    conf = mink.Configuration(leap.model)
    rng = np.random.default_rng(4)
    apart = touching = 0
    for _ in range(300):
        named = rng.uniform(leap.lower, leap.upper)
        conf.update(leap.qpos_from_named(named))
        pairs.update(conf)
        segments = pad_segments(leap, conf.data)
        t0, t1, rt = segments["thumb"]
        for k, f in enumerate(fingers):
            f0, f1, rf = segments[f]
            assert pairs.gap[k] == pytest.approx(float(capsule_gap(t0, t1, rt, f0, f1, rf)), abs=1e-12)
        apart += int((pairs.gap > 0).sum())
        touching += int((pairs.gap < 0).sum())
        # Central differences of the gaps along a random joint direction (both signs of gap).
        direction = rng.normal(size=leap.model.nv)
        step = 1e-6
        gaps = []
        for sign in (1.0, -1.0):
            probe = mink.Configuration(leap.model)
            probe.update(conf.data.qpos + sign * step * direction)
            other = PadPairs(leap, "thumb", fingers)
            other.update(probe)
            gaps.append(other.gap.copy())
        np.testing.assert_allclose(pairs.jacobian @ direction, (gaps[0] - gaps[1]) / (2 * step), atol=1e-6)
    assert apart > 100 and touching > 5, (apart, touching)


def test_collision_pairs_are_pads_against_other_fingers(leap) -> None:
    model = leap.model
    finger_of = finger_bodies(leap)
    governed = [("thumb", f) for f in ("index", "middle", "ring")]
    pairs = finger_collision_pairs(leap, governed)
    pads = {g: f for f, g in leap.pad_geoms.items()}
    assert len(pairs) == len(set(pairs)) > 20
    # The thumb's distal links against the long fingers' middle phalanges (the LEAP's pip and dip links).
    thumb_distal = {model.body(n).id for n in ("thumb_dip", "thumb_fingertip")}
    middle = {model.body(n).id for n in ("pip", "dip", "pip_2", "dip_2", "pip_3", "dip_3")}
    link_pairs = {(int(model.geom_bodyid[a]), int(model.geom_bodyid[b])) for a, b in pairs if a not in pads and b not in pads}
    assert link_pairs == {(t, m) for t in thumb_distal for m in middle}
    for a, b in pairs:
        fa, fb = finger_of[int(model.geom_bodyid[a])], finger_of[int(model.geom_bodyid[b])]
        assert fa != fb
        if a in pads and b in pads:
            assert {pads[a], pads[b]} not in [set(p) for p in governed], "thumb–finger pads belong to the aperture limit"
    # Every long finger's link geometry is paired with the thumb's pad (the pad that swept through them).
    thumb_pad = leap.pad_geoms["thumb"]
    for finger in ("index", "middle", "ring"):
        assert any(thumb_pad in p and finger_of[int(model.geom_bodyid[p[0] if p[1] == thumb_pad else p[1]])] == finger for p in pairs)


def test_collision_limit_rows_stop_an_approach(leap) -> None:
    # The thumb tip driven to the middle finger's PIP: without the limit its pad sinks into the
    # middle finger's base link, with it the pad stops at the surface.
    model = leap.model
    limit = FingerCollisionLimit(leap, [("thumb", f) for f in ("index", "middle", "ring")], gain=1.0, detection_m=0.02)
    ik = DiffIK(model, 0.95, np.full(model.nv, 0.12), 1e-5)
    depth = {}
    for label in ("free", "limited"):
        conf = mink.Configuration(model)
        conf.update(leap.qpos_from_named(leap.relaxed))
        tips = TipPositionTask(model, [leap.tip_sites["thumb"]])
        tips.target[:] = conf.data.xpos[model.body("pip_2").id]
        for _ in range(40):
            rows = limit.compute_qp_inequalities(conf, 1.0) if label == "limited" else None
            conf.update(conf.data.qpos + (ik.step(conf, [tips], rows.G, rows.h) if rows is not None else ik.step(conf, [tips])))
        depth[label] = -limit.distances(conf.data).min()
    assert depth["free"] > 0.005, "the target drives the unconstrained pad into the finger"
    assert depth["limited"] <= 0.001


def test_retargeted_motion_keeps_pads_out_of_other_fingers(right_model, motion_frames) -> None:
    fingers = ("index", "middle", "ring")
    depth = {}
    for label, detection in (("limit", RetargetOptions().collision_detection_m), ("none", 0.0)):
        rt = MinkRetargeter("leap_right", right_model, RetargetOptions(collision_detection_m=detection))
        q = np.array([rt.step(f).positions for f in motion_frames])
        depth[label] = commanded_kinematics(rt.hand, q, fingers)["penetration"]
    assert depth["limit"].max() <= 0.001 + 1e-9, f"deepest pad contact {1e3 * depth['limit'].max():.1f} mm"
    assert depth["none"].max() > depth["limit"].max()


def test_aperture_task_aims_the_pads_gap_not_the_caps(leap) -> None:
    # Pads that do not face each other are closest somewhere along their length, not at the caps:
    # a configuration already at the asked pad gap must leave the task nothing to do.
    model = leap.model
    pairs = PadPairs(leap, "thumb", ["index"])
    task = PadApertureTask(pairs, 0)
    conf = mink.Configuration(model)
    rng = np.random.default_rng(3)
    for _ in range(500):
        conf.update(leap.qpos_from_named(rng.uniform(leap.lower, leap.upper)))
        pairs.update(conf)
        cap_distance = float(np.linalg.norm(pairs.cap_offset[0]))
        radii = float(pairs.radius.sum())
        if pairs.gap[0] >= task.open_m and cap_distance - pairs.gap[0] > radii + 0.005:
            break
    else:
        pytest.fail("no configuration with the pads' closest points away from their caps")
    task.set_gap(conf, float(pairs.gap[0]), 1.0)
    np.testing.assert_allclose(task.compute_error(conf), 0.0, atol=1e-9)


def test_a_thumb_wedged_between_fingers_never_freezes_the_output(right_model) -> None:
    # In this free motion the thumb's pad ends up wedged where pushing each interpenetrating pair
    # apart is infeasible within one step. Holding the output then repeated the same QP every frame
    # (hundreds of held frames, tips 100+ mm off); the step is solved asking only "no deeper".
    rng = np.random.default_rng(11)
    betas = rng.normal(0.0, 1.0, 10)
    motion = generate_motion(MotionSpec(duration_s=4.0), rng)
    rt = MinkRetargeter("leap_right", right_model)
    results = [rt.step(f) for f in hand_frames(right_model, betas, motion.pose, motion.wrist_position, motion.times_ns)]
    assert rt.relaxed_steps > 0, "the motion no longer wedges the thumb (else this test shows nothing)"
    assert rt.solver_failures == 0 and all(r.diagnostics.solver_ok for r in results)
    q = np.array([r.positions for r in results])
    depth = commanded_kinematics(rt.hand, q, ("index", "middle", "ring"))["penetration"]
    assert depth.max() <= 0.002, f"deepest pad contact {1e3 * depth.max():.1f} mm"


def test_tip_reach_floor_is_zero_on_reachable_targets_and_the_overshoot_beyond_reach(leap) -> None:
    rng = np.random.default_rng(11)
    names = list(leap.tip_sites)
    # A smooth path through random in-limit configurations: every target is some configuration's tips.
    knots = rng.uniform(leap.lower, leap.upper, (4, len(leap.joint_names)))
    path = np.concatenate([np.linspace(a, b, 25, endpoint=False) for a, b in zip(knots[:-1], knots[1:])])
    reachable = np.array([[tip_positions(leap, q)[n] for n in names] for q in path])
    floor = tip_reach_floor(leap, reachable)
    assert np.quantile(floor, 0.95) < 5e-4, f"95th percentile {1e3 * np.quantile(floor, 0.95):.2f} mm on reachable targets"

    # Beyond the chain's length from its first joint, no configuration gets closer than the excess.
    beyond = reachable[:5].copy()
    excess = 0.03
    for k, name in enumerate(names):
        points = chain_points(leap, name, leap.neutral)
        reach = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        direction = points[-1] - points[0]
        beyond[:, k] = points[0] + (reach + excess) * direction / np.linalg.norm(direction)
    beyond[2, 1] = np.nan
    far = tip_reach_floor(leap, beyond)
    assert np.isnan(far[2, 1]) and np.isfinite(np.delete(far.ravel(), 2 * len(names) + 1)).all()
    assert np.nanmin(far) >= excess - 1e-9
