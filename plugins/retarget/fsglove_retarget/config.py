"""Robot-hand configuration: which URDF, palm, fingertips, finger mapping and hardware order.

A config is a small TOML file (or the same keys as a dict)::

    name = "my_hand"
    urdf = "my_hand.urdf"            # relative to the config file
    hand = "right"
    palm_link = "palm"
    package_dirs = ["."]             # where package://<pkg>/... is looked up
    hardware_offset = 0.0            # motor angle = joint angle + offset (rad)
    hardware_joints = ["j1", "j2"]   # motor order by joint name (default: actuated joints, URDF order)

    [fingers.index]                  # robot finger name
    human = "index"                  # the human finger that drives it
    tip_link = "index_tip"
    tip_offset = [0.0, 0.0, 0.0]     # m, in the tip link frame
    pad = { start = [0.0, 0.03, 0.0], end = [0.0, 0.01, 0.0], radius = 0.01, normal = [-1.0, 0.0, 0.0] }
                                     # optional contact capsule (tip link frame, m; end distal, normal palmar)

Joints are named, never indexed: every library orders them its own way.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsglove_sdk.hand.model_data import FINGERS

from fsglove_retarget import leap
from fsglove_retarget.pads import LEAP_PADS, Pad


class RobotConfigError(ValueError):
    """A robot config that cannot be used; the message names the file, key and problem."""


@dataclass(frozen=True)
class FingerConfig:
    """One robot finger: its tip, the human finger that drives it, and a factor on its length ratio.

    ``scale_factor`` multiplies the robot/user finger length ratio, for robot fingers whose
    chain has offsets that add length but no reach. ``pad`` is the fingertip's contact
    capsule in the tip link frame (pinch apertures are measured between pads).
    """

    name: str
    human: str
    tip_link: str
    tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale_factor: float = 1.0
    pad: Pad | None = None


@dataclass(frozen=True)
class RobotHandConfig:
    """A robot hand: URDF, palm link, fingers, hardware joint order and offset (rad).

    ``posture`` names the relaxed joint positions the IK starts from and is pulled toward
    (joints not named: zero, clipped into their limits).
    """

    name: str
    urdf: Path
    hand: str
    palm_link: str
    fingers: tuple[FingerConfig, ...]
    hardware_joints: tuple[str, ...] = ()
    hardware_offset: float = 0.0
    package_dirs: tuple[Path, ...] = ()
    load_meshes: bool = False
    posture: tuple[tuple[str, float], ...] = ()
    source: str = field(default="", compare=False)

    def finger(self, name: str) -> FingerConfig:
        """The robot finger called ``name``."""
        for f in self.fingers:
            if f.name == name:
                return f
        raise KeyError(f"robot {self.name!r} has no finger {name!r} (has {[f.name for f in self.fingers]})")


def _require(raw: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in raw:
        raise RobotConfigError(f"{where}: missing key {key!r}")
    value = raw[key]
    if not isinstance(value, kind):
        raise RobotConfigError(f"{where}: {key!r} must be a {kind.__name__}, got {type(value).__name__}")
    return value


def _finger(name: str, raw: Any, where: str) -> FingerConfig:
    at = f"{where}: fingers.{name}"
    if not isinstance(raw, Mapping):
        raise RobotConfigError(f"{at} must be a table")
    human = _require(raw, "human", str, at)
    if human not in FINGERS:
        raise RobotConfigError(f"{at}: human finger {human!r} is not one of {list(FINGERS)}")
    offset = raw.get("tip_offset", (0.0, 0.0, 0.0))
    if not (isinstance(offset, (list, tuple)) and len(offset) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in offset)):
        raise RobotConfigError(f"{at}: tip_offset must be three finite numbers (m), got {offset!r}")
    factor = raw.get("scale_factor", 1.0)
    if not isinstance(factor, (int, float)) or not 0.0 < factor < 10.0:
        raise RobotConfigError(f"{at}: scale_factor must be a number in (0, 10), got {factor!r}")
    return FingerConfig(name, human, _require(raw, "tip_link", str, at), tuple(float(v) for v in offset), float(factor), _pad(raw.get("pad"), at))


def _point(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and len(value) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)


def _pad(raw: Any, at: str) -> Pad | None:
    if raw is None:
        return None
    if not (isinstance(raw, Mapping) and all(_point(raw.get(k)) for k in ("start", "end", "normal")) and isinstance(raw.get("radius"), (int, float))):
        raise RobotConfigError(f"{at}: pad must be a table with start, end, normal (three finite numbers each) and radius (m), got {raw!r}")
    try:
        return Pad(*(tuple(float(v) for v in raw[k]) for k in ("start", "end")), float(raw["radius"]), tuple(float(v) for v in raw["normal"]))
    except ValueError as exc:
        raise RobotConfigError(f"{at}: {exc}") from None


def config_from_dict(raw: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".", source: str = "<dict>") -> RobotHandConfig:
    """Validate ``raw`` (the TOML keys) into a ``RobotHandConfig``; paths resolve against ``base_dir``."""
    base = Path(base_dir)
    hand = raw.get("hand", "right")
    if hand not in ("right", "left"):
        raise RobotConfigError(f"{source}: hand must be 'right' or 'left', got {hand!r}")
    fingers_raw = _require(raw, "fingers", Mapping, source)
    fingers = tuple(_finger(name, value, source) for name, value in fingers_raw.items())
    if not fingers:
        raise RobotConfigError(f"{source}: fingers must name at least one finger")
    humans = [f.human for f in fingers]
    if len(set(humans)) != len(humans):
        raise RobotConfigError(f"{source}: each human finger may drive one robot finger, got {humans}")
    joints = raw.get("hardware_joints", [])
    if not (isinstance(joints, (list, tuple)) and all(isinstance(j, str) for j in joints)) or len(set(joints)) != len(joints):
        raise RobotConfigError(f"{source}: hardware_joints must be a list of distinct joint names")
    offset = raw.get("hardware_offset", 0.0)
    if not isinstance(offset, (int, float)) or not math.isfinite(offset):
        raise RobotConfigError(f"{source}: hardware_offset must be a finite number (rad), got {offset!r}")
    posture = raw.get("posture", {})
    if not isinstance(posture, Mapping) or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in posture.values()):
        raise RobotConfigError(f"{source}: posture must be a table of joint name = finite number (rad)")
    dirs = raw.get("package_dirs", [])
    if not (isinstance(dirs, (list, tuple)) and all(isinstance(d, str) for d in dirs)):
        raise RobotConfigError(f"{source}: package_dirs must be a list of folders")
    return RobotHandConfig(
        name=str(raw.get("name", Path(str(raw.get("urdf", "robot"))).stem)),
        urdf=base / _require(raw, "urdf", str, source),
        hand=hand,
        palm_link=_require(raw, "palm_link", str, source),
        fingers=fingers,
        hardware_joints=tuple(joints),
        hardware_offset=float(offset),
        package_dirs=tuple(base / d for d in dirs),
        load_meshes=bool(raw.get("load_meshes", False)),
        posture=tuple((str(k), float(v)) for k, v in posture.items()),
        source=source,
    )


def load_robot_config(path: str | os.PathLike[str]) -> RobotHandConfig:
    """Read a robot config TOML file."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except OSError as exc:
        raise RobotConfigError(f"{p}: cannot read robot config: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RobotConfigError(f"{p}: not valid TOML: {exc}") from None
    return config_from_dict(raw, p.parent, str(p))


def leap_config(side: str = "right", urdf: str | os.PathLike[str] | None = None, load_meshes: bool | None = None) -> RobotHandConfig:
    """The LEAP hand: the generated model, or ``urdf`` (e.g. the official one).

    ``load_meshes``: None loads the URDF's meshes only when every mesh file it names exists
    (a URDF copied without its meshes still loads, with its primitive collision geometry);
    True requires them (a missing file is an error naming it); False never loads them.
    """
    path = Path(urdf) if urdf is not None else leap.write_leap_urdf(side)
    if load_meshes is None:
        load_meshes = urdf is not None and _meshes_present(path)
    fingers = tuple(FingerConfig(f, f, leap.TIP_LINKS[f], scale_factor=leap.SCALE_FACTOR.get(f, 1.0), pad=LEAP_PADS[f])
                    for f in ("thumb", "index", "middle", "ring"))  # fmt: skip
    return RobotHandConfig(
        name=f"leap_{side}",
        urdf=path,
        hand=side,
        palm_link=leap.palm_link(side),
        fingers=fingers,
        hardware_joints=leap.HARDWARE_ORDER,
        hardware_offset=leap.HARDWARE_OFFSET_RAD,
        package_dirs=(path.parent,),
        load_meshes=load_meshes,
        posture=tuple(leap.RELAXED_POSTURE.items()),
        source="builtin" if urdf is None else str(path),
    )


def _meshes_present(urdf: Path) -> bool:
    """True when every ``<mesh filename=...>`` of ``urdf`` resolves to an existing file."""
    from fsglove_retarget.robot import resolve_filename

    try:
        text = urdf.read_text()
    except OSError as exc:
        raise RobotConfigError(f"{urdf}: cannot read URDF: {exc.strerror or exc}") from None
    names = re.findall(r'<mesh[^>]*filename="([^"]+)"', text)
    try:
        return all(resolve_filename(n, urdf.parent, (urdf.parent,)).exists() for n in names)
    except RobotConfigError:
        return False


BUILTIN_ROBOTS = ("leap_right", "leap_left")


def robot_config(robot: "str | os.PathLike[str] | RobotHandConfig") -> RobotHandConfig:
    """A config from a built-in name (``leap_right``, ``leap_left``), a TOML path, or a config."""
    if isinstance(robot, RobotHandConfig):
        return robot
    text = str(robot)
    if text in BUILTIN_ROBOTS:
        return leap_config(text.removeprefix("leap_"))
    if text.endswith(".toml"):
        return load_robot_config(text)
    raise RobotConfigError(f"unknown robot {text!r}: use one of {list(BUILTIN_ROBOTS)} or a robot config .toml file")
