"""A robot hand loaded from a URDF (yourdfpy) and built into MuJoCo through ``mujoco.MjSpec``.

Building the spec ourselves keeps every link as a body (MuJoCo's URDF import
fuses fixed links, so tip links vanish), adds one site per fingertip, resolves
``package://`` and relative mesh paths, and turns URDF mimic joints into joint
equality constraints. Joints keep their URDF names; all lookups are by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import yourdfpy

from fsglove_sdk.rotations import matrix_to_quat

from fsglove_retarget.config import RobotConfigError, RobotHandConfig

TIP_SITE = "{}_tip"
"""MuJoCo site name of each robot finger's tip."""

PAD_GEOM = "{}_pad"
"""MuJoCo capsule geom name of each robot finger's pad (fingers whose config has a ``pad``)."""

PAD_GROUP = 4
"""MuJoCo geom group of the pads (drawn apart from the links' collision geometry, group 3)."""


def resolve_filename(filename: str, urdf_dir: Path, package_dirs: tuple[Path, ...]) -> Path:
    """Absolute path of a URDF mesh reference (``package://pkg/rel``, ``file://``, relative or absolute)."""
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        _, _, rel = rest.partition("/")
        for root in package_dirs + (urdf_dir,):
            for candidate in (root / rest, root / rel):
                if candidate.exists():
                    return candidate
        raise RobotConfigError(f"cannot resolve {filename!r}: not under any of {[str(d) for d in package_dirs + (urdf_dir,)]}")
    path = Path(filename)
    return path if path.is_absolute() else urdf_dir / path


@dataclass(frozen=True)
class RobotHand:
    """A compiled robot hand.

    Attributes:
        config: The configuration it was built from.
        model: MuJoCo model (fixed base: the URDF root is welded to the world).
        joint_names: Actuated (non-mimic) joints, URDF document order.
        mimic: Mimic joint name → (leader joint, multiplier, offset).
        qpos_index: ``(J,)`` qpos address of each of ``joint_names``.
        lower, upper: ``(J,)`` joint limits, rad (or m).
        tip_sites: Robot finger name → MuJoCo site id of its tip.
        pad_geoms: Robot finger name → MuJoCo capsule geom id of its pad (fingers with a pad).
    """

    config: RobotHandConfig
    model: mujoco.MjModel
    joint_names: tuple[str, ...]
    mimic: dict[str, tuple[str, float, float]]
    qpos_index: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    tip_sites: dict[str, int]
    pad_geoms: dict[str, int] = field(default_factory=dict)

    @property
    def neutral(self) -> np.ndarray:
        """``(J,)`` zero clipped into the limits: the posture the IK relaxes to."""
        return np.clip(0.0, self.lower, self.upper)

    @property
    def relaxed(self) -> np.ndarray:
        """``(J,)`` the config's relaxed posture (``neutral`` where it names no value), clipped into the limits."""
        q = self.neutral.copy()
        index = {n: i for i, n in enumerate(self.joint_names)}
        for name, value in self.config.posture:
            if name not in index:
                raise RobotConfigError(f"{self.config.source or self.config.name}: posture names unknown joint {name!r}")
            q[index[name]] = value
        return np.clip(q, self.lower, self.upper)

    def qpos_from_named(self, named: np.ndarray) -> np.ndarray:
        """Full MuJoCo ``qpos`` from ``(J,)`` positions in ``joint_names`` order (mimic joints follow)."""
        q = self.model.qpos0.copy()
        q[self.qpos_index] = named
        for name, (leader, mult, off) in self.mimic.items():
            q[self.model.joint(name).qposadr[0]] = mult * q[self.model.joint(leader).qposadr[0]] + off
        return q

    def hardware_vector(self, named: np.ndarray) -> np.ndarray:
        """Motor command vector: ``hardware_joints`` order, plus ``hardware_offset``."""
        order = self.config.hardware_joints or self.joint_names
        index = {n: i for i, n in enumerate(self.joint_names)}
        return np.array([named[index[n]] for n in order]) + self.config.hardware_offset


def _add_geometry(spec: mujoco.MjSpec, body: mujoco.MjsBody, link: yourdfpy.Link, config: RobotHandConfig, urdf_dir: Path) -> None:
    for kind, items in (("collision", link.collisions), ("visual", link.visuals)):
        for k, item in enumerate(items):
            g = item.geometry
            T = item.origin if item.origin is not None else np.eye(4)
            geom_kw = {"pos": T[:3, 3], "quat": matrix_to_quat(T[:3, :3])}
            if g.box is not None:
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_BOX, size=np.asarray(g.box.size) / 2.0)
            elif g.cylinder is not None:
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[g.cylinder.radius, g.cylinder.length / 2.0, 0.0])
            elif g.sphere is not None:
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[g.sphere.radius, 0.0, 0.0])
            elif g.mesh is not None and config.load_meshes:
                mesh_name = f"{link.name}_{kind}_{k}"
                scale = g.mesh.scale if g.mesh.scale is not None else 1.0
                spec.add_mesh(name=mesh_name, file=str(resolve_filename(g.mesh.filename, urdf_dir, config.package_dirs)),
                              scale=np.broadcast_to(np.asarray(scale, dtype=float), (3,)))  # fmt: skip
                geom_kw.update(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name)
            else:
                continue
            geom = body.add_geom(**geom_kw)
            # Visual geoms only show; collision geoms collide but not with their own hand's neighbours.
            geom.group = 2 if kind == "visual" else 3
            geom.contype = 0 if kind == "visual" else 1
            geom.conaffinity = 0 if kind == "visual" else 1
            geom.density = 0.0 if kind == "visual" else 1000.0


def build_spec(config: RobotHandConfig) -> tuple[mujoco.MjSpec, yourdfpy.URDF]:
    """The ``MjSpec`` of ``config``'s robot hand, with a site on each fingertip."""
    urdf_path = Path(config.urdf)
    if not urdf_path.exists():
        raise RobotConfigError(f"{config.source or config.name}: URDF {str(urdf_path)!r} does not exist")
    try:
        urdf = yourdfpy.URDF.load(str(urdf_path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted types on malformed files
        raise RobotConfigError(f"{urdf_path}: cannot parse URDF: {exc}") from None
    robot = urdf.robot
    links = {link.name: link for link in robot.links}
    children: dict[str, list[yourdfpy.Joint]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
    roots = set(links) - {j.child for j in robot.joints}
    if len(roots) != 1:
        raise RobotConfigError(f"{urdf_path}: expected one root link, found {sorted(roots)}")
    if config.palm_link not in links:
        raise RobotConfigError(f"{config.source or config.name}: palm_link {config.palm_link!r} is not a link of {urdf_path.name}")
    for f in config.fingers:
        if f.tip_link not in links:
            raise RobotConfigError(f"{config.source or config.name}: fingers.{f.name}.tip_link {f.tip_link!r} is not a link of {urdf_path.name}")

    spec = mujoco.MjSpec()
    spec.modelname = config.name
    spec.compiler.degree = False
    urdf_dir = urdf_path.parent
    tips = {f.tip_link: [] for f in config.fingers}
    for f in config.fingers:
        tips[f.tip_link].append(f)

    def add(link_name: str, parent_body: mujoco.MjsBody, joint: yourdfpy.Joint | None) -> None:
        T = joint.origin if joint is not None and joint.origin is not None else np.eye(4)
        body = parent_body.add_body(name=link_name, pos=T[:3, 3], quat=matrix_to_quat(T[:3, :3]))
        link = links[link_name]
        if joint is not None and joint.type in ("revolute", "continuous", "prismatic"):
            hinge = joint.type != "prismatic"
            axis = joint.axis if joint.axis is not None else np.array([1.0, 0.0, 0.0])
            jnt = body.add_joint(name=joint.name, type=mujoco.mjtJoint.mjJNT_HINGE if hinge else mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
            lim = joint.limit
            if joint.type != "continuous" and lim is not None and lim.lower is not None and lim.upper is not None:
                jnt.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                jnt.range = [lim.lower, lim.upper]
            elif joint.type != "continuous":
                raise RobotConfigError(f"{urdf_path}: joint {joint.name!r} has no lower/upper limit")
        if link.inertial is not None and link.inertial.mass is not None and link.inertial.mass > 0:
            Ti = link.inertial.origin if link.inertial.origin is not None else np.eye(4)
            I = np.asarray(link.inertial.inertia, dtype=float)
            body.explicitinertial = True
            body.mass = float(link.inertial.mass)
            body.ipos = Ti[:3, 3]
            body.iquat = matrix_to_quat(Ti[:3, :3])
            body.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
        elif joint is not None and joint.type != "fixed" and not (link.collisions or link.visuals):
            body.explicitinertial = True
            body.mass = 1e-3
            body.inertia = [1e-7, 1e-7, 1e-7]
        _add_geometry(spec, body, link, config, urdf_dir)
        for f in tips.get(link_name, []):
            body.add_site(name=TIP_SITE.format(f.name), pos=f.tip_offset, size=[0.004, 0.0, 0.0], rgba=[1.0, 0.3, 0.2, 1.0])
            if f.pad is not None:
                # Massless: the pad is where contact happens, its mass is already in the link's inertial.
                body.add_geom(name=PAD_GEOM.format(f.name), type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[f.pad.radius, 0.0, 0.0],
                              fromto=[*f.pad.start, *f.pad.end], group=PAD_GROUP, contype=1, conaffinity=1, density=0.0,
                              rgba=[0.95, 0.95, 0.9, 1.0])  # fmt: skip
        for child in children.get(link_name, []):
            add(child.child, body, child)

    add(roots.pop(), spec.worldbody, None)
    for j in robot.joints:
        if j.mimic is not None:
            mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
            spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=j.name, name2=j.mimic.joint, data=[off, mult] + [0.0] * 10)
    return spec, urdf


def load_robot(config: RobotHandConfig) -> RobotHand:
    """Compile ``config``'s hand: named joints, limits, tip sites."""
    spec, urdf = build_spec(config)
    try:
        model = spec.compile()
    except ValueError as exc:
        raise RobotConfigError(f"{config.urdf}: MuJoCo could not compile the hand: {exc}") from None
    mimic = {}
    for j in urdf.robot.joints:
        if j.mimic is not None:
            mimic[j.name] = (j.mimic.joint, 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier),
                             0.0 if j.mimic.offset is None else float(j.mimic.offset))  # fmt: skip
    names = tuple(j.name for j in urdf.robot.joints if j.type in ("revolute", "continuous", "prismatic") and j.name not in mimic)
    unknown = [n for n in config.hardware_joints if n not in names]
    if unknown:
        raise RobotConfigError(f"{config.source or config.name}: hardware_joints names unknown or mimic joints {unknown}; actuated joints are {list(names)}")
    qpos_index = np.array([model.joint(n).qposadr[0] for n in names], dtype=int)
    jnt = [model.joint(n) for n in names]
    limited = np.array([bool(model.jnt_limited[j.id]) for j in jnt])
    lower = np.where(limited, [model.jnt_range[j.id][0] for j in jnt], -np.pi)
    upper = np.where(limited, [model.jnt_range[j.id][1] for j in jnt], np.pi)
    sites = {f.name: int(model.site(TIP_SITE.format(f.name)).id) for f in config.fingers}
    pads = {f.name: int(model.geom(PAD_GEOM.format(f.name)).id) for f in config.fingers if f.pad is not None}
    return RobotHand(config, model, names, mimic, qpos_index, np.asarray(lower, float), np.asarray(upper, float), sites, pads)


def tip_positions(hand: RobotHand, named: np.ndarray, data: mujoco.MjData | None = None) -> dict[str, np.ndarray]:
    """Fingertip positions ``(3,)`` in the world (= URDF root) frame, m, for ``(J,)`` named positions."""
    data = data if data is not None else mujoco.MjData(hand.model)
    data.qpos[:] = hand.qpos_from_named(named)
    mujoco.mj_kinematics(hand.model, data)
    return {name: data.site_xpos[sid].copy() for name, sid in hand.tip_sites.items()}


def pad_segments(hand: RobotHand, data: mujoco.MjData) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """Finger → pad capsule ``(start (3,), end (3,), radius)`` in the world frame, m, from ``data``'s kinematics."""
    out = {}
    for name, g in hand.pad_geoms.items():
        half = hand.model.geom_size[g, 1] * data.geom_xmat[g].reshape(3, 3)[:, 2]
        out[name] = (data.geom_xpos[g] - half, data.geom_xpos[g] + half, float(hand.model.geom_size[g, 0]))
    return out


def palm_pose(hand: RobotHand) -> tuple[np.ndarray, np.ndarray]:
    """``(world_R_palm (3, 3), world_p_palm (3,))`` of the palm link (fixed to the root)."""
    data = mujoco.MjData(hand.model)
    mujoco.mj_kinematics(hand.model, data)
    bid = hand.model.body(hand.config.palm_link).id
    return data.xmat[bid].reshape(3, 3).copy(), data.xpos[bid].copy()


def finger_chain(hand: RobotHand, finger: str) -> list[int]:
    """MuJoCo body ids between the palm (excluded) and ``finger``'s tip body, palm side first."""
    model = hand.model
    palm = model.body(hand.config.palm_link).id
    body = int(model.site_bodyid[hand.tip_sites[finger]])
    bodies = []
    while body != palm:
        if body == 0:
            raise RobotConfigError(f"{hand.config.name}: tip of finger {finger!r} is not below palm_link {hand.config.palm_link!r}")
        bodies.append(body)
        body = int(model.body_parentid[body])
    return bodies[::-1]


def _body_joints(model: mujoco.MjModel, body: int) -> range:
    return range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body])


def chain_points(hand: RobotHand, finger: str, named: np.ndarray) -> np.ndarray:
    """``(K, 3)`` world positions of the joints from the palm to ``finger``'s tip, then the tip, m."""
    model = hand.model
    data = mujoco.MjData(model)
    data.qpos[:] = hand.qpos_from_named(named)
    mujoco.mj_kinematics(model, data)
    joints = [data.xanchor[j].copy() for b in finger_chain(hand, finger) for j in _body_joints(model, b)]
    if not joints:
        raise RobotConfigError(f"{hand.config.name}: finger {finger!r} has no joint between palm and tip")
    return np.vstack(joints + [data.site_xpos[hand.tip_sites[finger]][None]])


def finger_qpos_index(hand: RobotHand, finger: str) -> np.ndarray:
    """``(K,)`` qpos addresses of the joints between the palm and ``finger``'s tip, palm side first."""
    model = hand.model
    return np.array([model.jnt_qposadr[j] for b in finger_chain(hand, finger) for j in _body_joints(model, b)], dtype=int)
