"""``examples/leap_teleop.py``: the simulated glove drives a MuJoCo LEAP hand and its pinches close."""

from __future__ import annotations

import runpy
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "leap_teleop.py"


def test_leap_teleop_example_closes_pinches_in_mujoco(capsys) -> None:
    main = runpy.run_path(str(EXAMPLE))["main"]
    result = main(seed=3, free_s=0.5)
    out = capsys.readouterr().out
    assert "calibrated from" in out and "retargeter 'mink'" in out
    assert set(result) == {"index", "middle", "ring"}
    for finger, r in result.items():
        # The retargeted joints bring the robot pads into contact at their surfaces (median over the hold)…
        assert -0.001 <= r["commanded_m"] <= 0.003, (finger, r)
        # …and in MuJoCo the servos bring the pads together (≤ 3 mm apart). They may sink into each
        # other there: the servos keep pushing and MuJoCo's contacts are soft (measured −10 … 1 mm);
        # the commanded configuration above is what never interpenetrates.
        assert r["mujoco_m"] <= 0.003, (finger, r)
