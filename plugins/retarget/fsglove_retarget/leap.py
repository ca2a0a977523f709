"""The LEAP hand (right and left) as kinematic facts, and a URDF generator for them.

The facts — joint names "0".."15", origins, axes, limits and the fingertip
offsets — are the LEAP hand's published kinematics (MIT licence). The geometry
is the project's own: one cylinder per link spanning the link to its child
joints (the distal links to where their pad begins: ``pads.LEAP_PADS``), and a
box palm, enough for collision checks and a MuJoCo preview. Joint names and tip links match the official URDF, so the same robot
config runs on the official model with meshes (``RobotHandConfig.urdf``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_retarget.pads import LEAP_PADS

HARDWARE_OFFSET_RAD = math.pi
"""LEAP motor angle = model joint angle + π."""


@dataclass(frozen=True)
class JointFact:
    """One URDF joint: origin ``xyz`` (m) and ``rpy`` (rad) in the parent link frame, axis, limits (rad)."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    lower: float = 0.0
    upper: float = 0.0


_H = 1.57079
_PI = 3.14159

_FINGER_CHAIN = (
    # (joint, parent, child, xyz, rpy, lower, upper) inside one finger; {s} is the link suffix.
    ("abd", "mcp_joint{s}", "pip{s}", (-0.0122, 0.0381, 0.0145), (-_H, 0.0, _H), -1.047, 1.047),
    ("pip", "pip{s}", "dip{s}", (0.015, 0.0143, -0.013), (_H, -_H, 0.0), -0.506, 1.885),
    ("dip", "dip{s}", "fingertip{s}", (0.0, -0.0361, 0.0002), (0.0, 0.0, 0.0), -0.366, 2.042),
)
"""Per finger after the MCP flexion joint: the abduction joint, then PIP, DIP."""

_MCP_FLEX_RANGE = (-0.314, 2.23)
_DIP_XYZ = {"ring": (0.0, -0.03609, 0.0002)}
"""The official URDF places the ring finger's DIP joint 10 µm closer than the others'."""
_FINGER_SUFFIX = {"index": "", "middle": "_2", "ring": "_3"}
_FINGER_FIRST_JOINT = {"index": 0, "middle": 4, "ring": 8}

_SIDE_FACTS = {
    "right": {
        "palm": "palm_lower",
        "thumb_base": "thumb_temp_base",
        "base_xyz": (0.0, 0.038, 0.098),
        "mcp_xyz": {"index": (-0.0070, 0.0230, -0.0187), "middle": (-0.0071, -0.0224, -0.0187), "ring": (-0.00709, -0.0678, -0.0187)},
        "thumb": (
            ((-0.0693, -0.0012, -0.0216), (0.0, _H, 0.0), -0.349, 2.094),
            ((0.0, 0.0143, -0.013), (_H, -_H, 0.0), -0.47, 2.443),
        ),
    },
    "left": {
        "palm": "palm_lower_left",
        "thumb_base": "thumb_left_temp_base",
        "base_xyz": (0.015, 0.055, 0.17),
        "mcp_xyz": {"index": (-0.0825, -0.0857, 0.0078), "middle": (-0.0825, -0.0403, 0.0078), "ring": (-0.0825, 0.0051, 0.0078)},
        "thumb": (
            ((-0.1448, -0.0900, 0.0049), (0.0, _H, 0.0), -2.094, 0.349),
            ((0.0, -0.0143, -0.013), (-_H, -_H, 0.0), -2.443, 0.47),
        ),
    },
}
"""What differs between the right and the left LEAP hand: palm link, MCP and thumb base placement."""

TIP_LINKS = {"thumb": "thumb_tip_head", "index": "index_tip_head", "middle": "middle_tip_head", "ring": "ring_tip_head"}
"""Fingertip links of the LEAP URDF (fixed to the distal links)."""

_TIP_OFFSETS = {"thumb": ("thumb_fingertip", (0.0, -0.06, -0.015)), "index": ("fingertip", (0.0, -0.048, 0.015)),
                "middle": ("fingertip_2", (0.0, -0.048, 0.015)), "ring": ("fingertip_3", (0.0, -0.048, 0.015))}  # fmt: skip

FINGER_JOINTS = {"index": ("1", "0", "2", "3"), "middle": ("5", "4", "6", "7"), "ring": ("9", "8", "10", "11"), "thumb": ("12", "13", "14", "15")}
"""LEAP joints of each finger, palm to tip (for fingers: MCP flexion, MCP abduction, PIP, DIP)."""

SCALE_FACTOR = {"thumb": 0.75}
"""The LEAP thumb chain's side offsets add length but little reach: its length ratio is scaled down."""

RELAXED_POSTURE = {"1": 0.2, "2": 0.2, "3": 0.1, "5": 0.2, "6": 0.2, "7": 0.1, "9": 0.2, "10": 0.2, "11": 0.1,
                   "12": 0.9, "13": 0.3, "14": 0.5, "15": 0.2}  # fmt: skip
"""Relaxed posture, rad: fingers slightly curled, thumb turned toward opposition (away from the
hyperextended basin a pinch cannot be reached from)."""

HARDWARE_ORDER = tuple(str(i) for i in range(16))
"""Motor index k drives joint ``str(k)``."""


def _check_side(side: str) -> str:
    if side not in _SIDE_FACTS:
        raise ValueError(f"LEAP hand side must be 'right' or 'left', got {side!r}")
    return side


def leap_joint_facts(side: str) -> list[JointFact]:
    """Every joint of the ``side`` LEAP hand (revolute "0".."15" and the fixed base/tip joints), official URDF order."""
    f = _SIDE_FACTS[_check_side(side)]
    palm = f["palm"]
    joints = [JointFact("base_joint", "fixed", "base", palm, f["base_xyz"], (0.0, -_H, 0.0))]
    for finger, suffix in _FINGER_SUFFIX.items():
        first = _FINGER_FIRST_JOINT[finger]
        chain = [JointFact(str(first + (0 if k == 0 else k + 1)), "revolute", parent.format(s=suffix), child.format(s=suffix),
                           _DIP_XYZ.get(finger, xyz) if role == "dip" else xyz, rpy, lower=lo, upper=hi)
                 for k, (role, parent, child, xyz, rpy, lo, hi) in enumerate(_FINGER_CHAIN)]  # fmt: skip
        flexion = JointFact(str(first + 1), "revolute", palm, f"mcp_joint{suffix}", f["mcp_xyz"][finger], (_H, _H, 0.0),
                            lower=_MCP_FLEX_RANGE[0], upper=_MCP_FLEX_RANGE[1])  # fmt: skip
        # Document order of the official URDF ("0", "1", "2", "3" per finger): yourdfpy keeps it, so
        # ``RetargetResult.positions`` has the same order on the generated and the official model.
        joints += [chain[0], flexion, *chain[1:]]
    (t12_xyz, t12_rpy, t12_lo, t12_hi), (t13_xyz, t13_rpy, t13_lo, t13_hi) = f["thumb"]
    base = f["thumb_base"]
    joints += [
        JointFact("12", "revolute", palm, base, t12_xyz, t12_rpy, lower=t12_lo, upper=t12_hi),
        JointFact("13", "revolute", base, "thumb_pip", t13_xyz, t13_rpy, lower=t13_lo, upper=t13_hi),
        JointFact("14", "revolute", "thumb_pip", "thumb_dip", (0.0, 0.0145, -0.017), (-_H, 0.0, 0.0), lower=-1.20, upper=1.90),
        JointFact("15", "revolute", "thumb_dip", "thumb_fingertip", (0.0, 0.0466, 0.0002), (0.0, 0.0, _PI), lower=-1.34, upper=1.88),
    ]
    for finger, (parent, offset) in _TIP_OFFSETS.items():
        joints.append(JointFact(f"{finger}_tip", "fixed", parent, TIP_LINKS[finger], offset, (0.0, 0.0, 0.0)))
    return joints


def palm_link(side: str) -> str:
    """Name of the palm link of the ``side`` LEAP hand."""
    return _SIDE_FACTS[_check_side(side)]["palm"]


def _fmt(values: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _segment_cylinder(start: np.ndarray, end: np.ndarray, radius: float) -> str:
    """A URDF cylinder from ``start`` to ``end`` (link frame, m); its z axis is turned onto the segment."""
    d = end - start
    length = float(np.linalg.norm(d))
    u = d / length
    pitch = math.acos(max(-1.0, min(1.0, float(u[2]))))
    yaw = math.atan2(float(u[1]), float(u[0]))
    mid = (start + end) / 2.0
    return (f'<origin xyz="{_fmt(mid)}" rpy="0 {pitch:.6g} {yaw:.6g}"/>'
            f'<geometry><cylinder radius="{radius:g}" length="{length:.6g}"/></geometry>')  # fmt: skip


def _link_geometry(link: str, children: list[np.ndarray], is_palm: bool) -> str:
    if not children:
        return ""
    if is_palm:
        pts = np.vstack([np.zeros(3)] + children)
        lo, hi = pts.min(0) - 0.01, pts.max(0) + 0.01
        body = f'<origin xyz="{_fmt((lo + hi) / 2)}" rpy="0 0 0"/><geometry><box size="{_fmt(hi - lo)}"/></geometry>'
    else:
        far = max(children, key=lambda p: float(np.linalg.norm(p)))
        if np.linalg.norm(far) < 1e-4:
            return ""
        body = _segment_cylinder(np.zeros(3), far, 0.009)
    return f"<visual>{body}</visual><collision>{body}</collision>"


def leap_urdf(side: str) -> str:
    """URDF text of the generated ``side`` LEAP hand (primitive geometry, no meshes)."""
    joints = leap_joint_facts(side)
    links = ["base"] + [j.child for j in joints]
    children: dict[str, list[np.ndarray]] = {name: [] for name in links}
    pads = {TIP_LINKS[f]: pad for f, pad in LEAP_PADS.items()}
    for j in joints:
        end = np.asarray(j.xyz, dtype=float)
        if j.child in pads:
            # The distal link's cylinder stops where the pad capsule (added by the robot config) begins.
            end = end + np.asarray(pads[j.child].start)
        children[j.parent].append(end)
    palm = palm_link(side)
    out = ['<?xml version="1.0"?>', f'<robot name="leap_{side}">']
    for name in links:
        geometry = _link_geometry(name, children[name], name == palm)
        inertial = ""
        if name not in ("base",) and not name.endswith("_tip_head"):
            inertial = '<inertial><mass value="0.03"/><inertia ixx="3e-6" iyy="3e-6" izz="3e-6" ixy="0" ixz="0" iyz="0"/></inertial>'
        out.append(f'  <link name="{name}">{geometry}{inertial}</link>')
    for j in joints:
        limit = "" if j.type == "fixed" else f'<axis xyz="{_fmt(j.axis)}"/><limit lower="{j.lower:g}" upper="{j.upper:g}" effort="0.95" velocity="8.48"/>'
        out.append(f'  <joint name="{j.name}" type="{j.type}"><parent link="{j.parent}"/><child link="{j.child}"/>'
                   f'<origin xyz="{_fmt(j.xyz)}" rpy="{_fmt(j.rpy)}"/>{limit}</joint>')  # fmt: skip
    out.append("</robot>")
    return "\n".join(out) + "\n"


def cache_dir() -> Path:
    """Where generated robot descriptions are written (``$FSGLOVE_CACHE`` or ``~/.cache/fsglove``)."""
    root = os.environ.get("FSGLOVE_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "fsglove")
    return Path(root) / "robots"


def write_leap_urdf(side: str, directory: str | os.PathLike[str] | None = None) -> Path:
    """Write the generated ``side`` LEAP URDF (``leap_<side>.urdf``) into ``directory`` and return its path.

    The file is rewritten only when its text changed, so concurrent readers never see a partial file.
    """
    text = leap_urdf(side)
    folder = Path(directory) if directory is not None else cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"leap_{side}.urdf"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path
