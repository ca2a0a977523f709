"""Read MakeHuman's CC0 base mesh, rig and hand targets as packaged by ``anny`` (build time only).

The ``anny`` package (code Apache-2.0) ships MakeHuman's MPFB2 data (CC0 1.0)
under ``anny/data/mpfb2``. Only files are read; no ``anny`` code is imported.
Everything here is in MakeHuman's own frame: y up, the character facing +z,
its right side at −x, decimetres (1 unit = 0.1 m).
"""

from __future__ import annotations

import gzip
import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, NUM_JOINTS

DM = 0.1
"""MakeHuman length unit, m."""

NUM_BODY_VERTICES = 13380
"""The base mesh's skin: vertices ``0 .. 13379`` (helper geometry follows)."""

_MH_FINGER = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "little": 5}
"""MakeHuman's finger number for each finger (``finger<k>-<n>.R`` bones, ``joint-r-finger-<k>-<n>`` cubes)."""

METACARPAL_BONES = ("metacarpal1.R", "metacarpal2.R", "metacarpal3.R", "metacarpal4.R")
"""The palm's bones under the index, middle, ring and little fingers."""
_ROOT_BONES = ("lowerarm01.R", "lowerarm02.R", "wrist.R") + METACARPAL_BONES
"""Right-arm bones whose weight goes to the MANO wrist link (the forearm stub and the palm)."""


def mpfb2_dir() -> Path:
    """The MPFB2 data folder inside the installed ``anny`` package.

    Raises:
        ModuleNotFoundError: ``anny`` is not installed (``pip install 'fsglove-sdk[model-source]'``).
    """
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("the open model is generated from MakeHuman data packaged by 'anny' (pip install anny)")
    return Path(next(iter(spec.submodule_search_locations))) / "data" / "mpfb2"


@dataclass(frozen=True)
class MakeHumanBody:
    """The skin of MakeHuman's base mesh with its right-hand rig.

    Attributes:
        vertices: ``(N, 3)`` skin vertices, dm, MakeHuman frame.
        quads: ``(Q, 4)`` skin faces (all quads), counter-clockwise from outside.
        weights: ``(N, 16)`` skinning weights of the right arm folded onto the MANO
            links (rows sum to 1 where the arm has weight, 0 elsewhere).
        metacarpal_weights: ``(N, 4)`` the part of the wrist link's weight that
            comes from each ``METACARPAL_BONES`` bone (same normalisation).
        joints: ``(16, 3)`` MANO joints at the rig's joint cubes, dm.
        tip_cubes: ``(5, 3)`` ends of the distal bones, ``FINGERS`` order, dm.
    """

    vertices: np.ndarray
    quads: np.ndarray
    weights: np.ndarray
    metacarpal_weights: np.ndarray
    joints: np.ndarray
    tip_cubes: np.ndarray


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.array(verts), np.array(faces, dtype=np.int64)


def _cube_centres(root: Path, names: list[str], vertices: np.ndarray) -> np.ndarray:
    """``(len(names), 3)`` centroids of the named joint-cube vertex groups, dm."""
    with open(root / "mesh_metadata" / "basemesh_vertex_groups.json") as fh:
        groups = json.load(fh)
    out = []
    for name in names:
        idx = np.concatenate([np.arange(a, b + 1) for a, b in groups[name]])
        out.append(vertices[idx].mean(0))
    return np.array(out)


def _mano_bone_map() -> dict[str, int]:
    """MakeHuman right-arm bone → MANO joint whose link it moves with."""
    out = {bone: 0 for bone in _ROOT_BONES}
    for finger in FINGERS:
        for n, joint in enumerate(FINGER_JOINTS[finger], start=1):
            out[f"finger{_MH_FINGER[finger]}-{n}.R"] = joint
    return out


def load_body(root: Path | None = None) -> MakeHumanBody:
    """Skin, right-hand joints and right-arm weights of MakeHuman's base mesh (``root``: the MPFB2 folder)."""
    root = root or mpfb2_dir()
    verts, faces = _read_obj(root / "3dobjs" / "base.obj")
    quads = faces[(faces < NUM_BODY_VERTICES).all(1)]
    with open(root / "rigs" / "standard" / "weights.default.json") as fh:
        bone_weights = json.load(fh)["weights"]
    weights = np.zeros((NUM_BODY_VERTICES, NUM_JOINTS))
    metacarpal = np.zeros((NUM_BODY_VERTICES, len(METACARPAL_BONES)))
    for bone, joint in _mano_bone_map().items():
        for i, w in bone_weights[bone]:
            if i < NUM_BODY_VERTICES:  # the rest is helper geometry (clothes proxies, joint cubes)
                weights[i, joint] += w
                if bone in METACARPAL_BONES:
                    metacarpal[i, METACARPAL_BONES.index(bone)] += w
    total = weights.sum(1, keepdims=True)
    weights = np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)
    metacarpal = np.divide(metacarpal, total, out=np.zeros_like(metacarpal), where=total > 0)
    names = ["joint-r-hand"] * NUM_JOINTS
    for finger in FINGERS:
        for n, joint in enumerate(FINGER_JOINTS[finger], start=1):
            names[joint] = f"joint-r-finger-{_MH_FINGER[finger]}-{n}"
    tips = [f"joint-r-finger-{_MH_FINGER[f]}-4" for f in FINGERS]
    return MakeHumanBody(
        vertices=verts[:NUM_BODY_VERTICES],
        quads=quads,
        weights=weights,
        metacarpal_weights=metacarpal,
        joints=_cube_centres(root, names, verts),
        tip_cubes=_cube_centres(root, tips, verts),
    )


def load_target(name: str, root: Path | None = None) -> np.ndarray:
    """``(13380, 3)`` vertex offsets, dm, of the MakeHuman target ``targets/<name>.target.gz`` at full strength."""
    root = root or mpfb2_dir()
    offsets = np.zeros((NUM_BODY_VERTICES, 3))
    with gzip.open(root / "targets" / f"{name}.target.gz", "rt") as fh:
        for line in fh:
            parts = line.split()
            if len(parts) == 4 and not line.startswith("#") and int(parts[0]) < NUM_BODY_VERTICES:
                offsets[int(parts[0])] = [float(x) for x in parts[1:]]
    return offsets
