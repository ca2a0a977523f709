"""The generated LEAP model: names, limits, tips, and two kinematics libraries agreeing by joint name."""

from __future__ import annotations

import numpy as np
import pytest

from fsglove_retarget import leap
from fsglove_retarget.config import leap_config
from fsglove_retarget.robot import load_robot, tip_positions
from fsglove_retarget.verify import fk_tips


@pytest.mark.parametrize("side", ["right", "left"])
def test_leap_joints_limits_and_tips(side: str) -> None:
    hand = load_robot(leap_config(side))
    assert sorted(hand.joint_names, key=int) == [str(i) for i in range(16)]
    facts = {j.name: j for j in leap.leap_joint_facts(side) if j.type == "revolute"}
    for k, name in enumerate(hand.joint_names):
        assert (hand.lower[k], hand.upper[k]) == pytest.approx((facts[name].lower, facts[name].upper))
    assert set(hand.tip_sites) == {"thumb", "index", "middle", "ring"}
    tips = tip_positions(hand, hand.neutral)
    # Straight fingers at zero: index, middle and ring tips sit in one row, ~45 mm apart.
    assert np.linalg.norm(tips["index"] - tips["middle"]) == pytest.approx(0.0454, abs=0.002)
    assert np.linalg.norm(tips["middle"] - tips["ring"]) == pytest.approx(0.0454, abs=0.002)


def test_pytorch_kinematics_matches_mujoco_by_name() -> None:
    import pytorch_kinematics as pk

    hand = load_robot(leap_config("right"))
    pk_names = pk.build_chain_from_urdf(hand.config.urdf.read_bytes()).get_joint_parameter_names()
    assert sorted(pk_names, key=int) == sorted(hand.joint_names, key=int)
    rng = np.random.default_rng(0)
    q = rng.uniform(hand.lower, hand.upper, (20, len(hand.joint_names)))
    pk_tips = fk_tips(hand, q)
    for i in range(len(q)):
        mj = tip_positions(hand, q[i])
        for f in mj:
            assert np.linalg.norm(pk_tips[f][i] - mj[f]) < 1e-6


def test_hardware_vector_is_motor_order_plus_pi() -> None:
    hand = load_robot(leap_config("right"))
    q = np.arange(len(hand.joint_names)) * 0.01
    hw = hand.hardware_vector(q)
    named = dict(zip(hand.joint_names, q))
    assert hw == pytest.approx([named[str(k)] + np.pi for k in range(16)])
