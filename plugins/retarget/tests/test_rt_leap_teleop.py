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
        # The retargeted joints bring the robot tips together…
        assert r["commanded_m"] <= 0.010, (finger, r)
        # …and in MuJoCo the fingertip pads meet and stay pressed; the tip sites sit inside the pads,
        # so they stay about two pad half-thicknesses (here ≤ 20 mm) apart.
        assert r["contact"] >= 0.9, (finger, r)
        assert r["mujoco_m"] <= 0.020, (finger, r)
