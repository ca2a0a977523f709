"""The retargeted robot hand as one triangle mesh, from its MuJoCo model.

Each visual geom (the collision geoms when the model has no visual ones) is
turned into a small mesh in its own frame once; per frame the geoms' world
poses from MuJoCo's forward kinematics place them. ``mujoco`` and ``trimesh``
are imported only here, when a robot is shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VISUAL_GROUP = 2
COLLISION_GROUP = 3


@dataclass(frozen=True)
class GeomMesh:
    """Robot geoms as one mesh.

    Attributes:
        geom_ids: ``(G,)`` MuJoCo geom ids drawn.
        geom_vertices: ``(N, 3)`` vertices, each in its geom's frame, m.
        vertex_geom: ``(N,)`` index into ``geom_ids`` of each vertex.
        faces: ``(F, 3)`` triangles into the combined vertex array.
    """

    geom_ids: np.ndarray
    geom_vertices: np.ndarray
    vertex_geom: np.ndarray
    faces: np.ndarray


def _primitive(model, g: int) -> tuple[np.ndarray, np.ndarray] | None:
    import mujoco
    import trimesh

    kind = int(model.geom_type[g])
    size = model.geom_size[g]
    T = mujoco.mjtGeom
    if kind == T.mjGEOM_BOX:
        m = trimesh.creation.box(extents=2.0 * size)
    elif kind == T.mjGEOM_SPHERE:
        m = trimesh.creation.icosphere(subdivisions=1, radius=size[0])
    elif kind == T.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
        m.apply_scale(size)
    elif kind == T.mjGEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=12)
    elif kind == T.mjGEOM_CAPSULE:
        m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[8, 8])
    elif kind == T.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        return np.asarray(model.mesh_vert[v0 : v0 + nv], float), np.asarray(model.mesh_face[f0 : f0 + nf], np.int64)
    else:
        return None
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def robot_geom_mesh(model) -> GeomMesh:
    """The drawable geoms of a ``mujoco.MjModel`` (visual group, else collision group) as one mesh."""
    groups = np.asarray(model.geom_group)
    group = VISUAL_GROUP if (groups == VISUAL_GROUP).any() else COLLISION_GROUP
    ids, verts, owner, faces = [], [], [], []
    count = 0
    for g in np.flatnonzero(groups == group):
        prim = _primitive(model, int(g))
        if prim is None:
            continue
        v, f = prim
        owner.append(np.full(len(v), len(ids)))
        ids.append(int(g))
        verts.append(v)
        faces.append(f + count)
        count += len(v)
    if not ids:
        raise ValueError(f"robot model {model.names[:20]!r}…: no drawable geoms in group {group}")
    return GeomMesh(np.array(ids), np.concatenate(verts), np.concatenate(owner), np.concatenate(faces).astype(np.uint32))


def posed_vertices(mesh: GeomMesh, geom_xpos: np.ndarray, geom_xmat: np.ndarray) -> np.ndarray:
    """``(N, 3)`` mesh vertices in the robot world from MuJoCo's ``data.geom_xpos`` ``(ngeom, 3)`` and ``geom_xmat`` ``(ngeom, 9)``."""
    R = np.asarray(geom_xmat, float).reshape(-1, 3, 3)[mesh.geom_ids][mesh.vertex_geom]
    p = np.asarray(geom_xpos, float)[mesh.geom_ids][mesh.vertex_geom]
    return np.einsum("nij,nj->ni", R, mesh.geom_vertices) + p


def palm_frame(bases: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """``(3, 3)`` frame (columns forward, across, normal) from ``(F, 3)`` long-finger bases and tips at rest, F ≥ 2.

    The same construction the retargeter aligns the two hands with, so the drawn
    robot faces the way the retargeting maps the hand.
    """
    bases = np.asarray(bases, float)
    tips = np.asarray(tips, float)
    forward = tips.mean(0) - bases.mean(0)
    forward /= np.linalg.norm(forward)
    across = bases[-1] - bases[0]
    across = across - forward * (across @ forward)
    across /= np.linalg.norm(across)
    return np.column_stack([forward, across, np.cross(forward, across)])
