"""The generated LEAP against the official URDF's facts (``../shared/reference/leap_hand``), when present.

Independent facts: the reference file is parsed by yourdfpy, never generated from our table, so a
wrong limit, origin or axis in ``leap.py`` fails here (the mutation test proves it does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from fsglove_retarget import leap
from fsglove_retarget.config import leap_config
from fsglove_retarget.robot import load_robot, tip_positions

REFERENCE = Path(__file__).resolve().parents[3] / ".." / "shared" / "reference" / "leap_hand"


def _reference(side: str) -> Path:
    path = REFERENCE / f"leap_hand_{side}.urdf"
    if not path.exists():
        pytest.skip(f"reference LEAP URDF not present at {path}")
    return path


def mismatches(side: str, reference: Path, tmp_path: Path) -> list[str]:
    """Joints whose origin (1e-6 m / rad), axis or limits differ, and tips whose FK differs by > 0.01 mm."""
    ref = yourdfpy.URDF.load(str(reference), load_meshes=False, build_scene_graph=False).robot
    gen = yourdfpy.URDF.load(str(leap.write_leap_urdf(side, tmp_path)), load_meshes=False, build_scene_graph=False).robot
    ref_j, gen_j = {j.name: j for j in ref.joints}, {j.name: j for j in gen.joints}
    out = [f"joint set differs: {sorted(set(ref_j) ^ set(gen_j))}"] if set(ref_j) != set(gen_j) else []
    for name, r in ref_j.items():
        g = gen_j.get(name)
        if g is None:
            continue
        if not np.allclose(r.origin, g.origin, atol=1e-6):
            out.append(f"joint {name}: origin differs")
        if r.type != "fixed" and not np.allclose(r.axis, g.axis):
            out.append(f"joint {name}: axis differs")
        if r.limit is not None and (abs(r.limit.lower - g.limit.lower) > 1e-9 or abs(r.limit.upper - g.limit.upper) > 1e-9):
            out.append(f"joint {name}: limits {g.limit.lower}..{g.limit.upper}, reference {r.limit.lower}..{r.limit.upper}")
    if [j.name for j in ref.joints] != [j.name for j in gen.joints]:
        out.append("joint document order differs")
    hand_ref = load_robot(leap_config(side, urdf=reference))
    hand_gen = load_robot(leap_config(side, urdf=tmp_path / f"leap_{side}.urdf"))
    rng = np.random.default_rng(7)
    for q in rng.uniform(hand_ref.lower, hand_ref.upper, (200, len(hand_ref.joint_names))):
        a, b = tip_positions(hand_ref, q), tip_positions(hand_gen, q)
        worst = max(float(np.linalg.norm(a[f] - b[f])) for f in a)
        if worst > 1e-5:
            out.append(f"tip FK differs by {1e3 * worst:.3f} mm")
            break
    return out


@pytest.mark.parametrize("side", ["right", "left"])
def test_generated_leap_matches_the_official_urdf(side: str, tmp_path: Path) -> None:
    assert mismatches(side, _reference(side), tmp_path) == []


@pytest.mark.parametrize(
    "mutate",
    [
        lambda mp: mp.setattr(leap, "_MCP_FLEX_RANGE", (-0.314, 1.0)),
        lambda mp: mp.setitem(leap._SIDE_FACTS["right"]["mcp_xyz"], "index", (-0.0070, 0.0330, -0.0187)),
    ],
    ids=["mcp-limit-1.0", "index-mcp-origin-10mm"],
)
def test_a_wrong_fact_fails(mutate, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    reference = _reference("right")
    mutate(monkeypatch)
    found = mismatches("right", reference, tmp_path)
    assert found, "a changed limit or origin must be detected"


def test_meshless_official_urdf_loads_with_the_generated_joint_order() -> None:
    reference = _reference("right")
    config = leap_config("right", urdf=reference)
    assert not config.load_meshes  # the reference copy has no mesh files
    hand = load_robot(config)
    assert hand.joint_names == load_robot(leap_config("right")).joint_names == tuple(str(i) for i in range(16))
    assert set(hand.pad_geoms) == {"thumb", "index", "middle", "ring"}
