"""Save and load MANO-format models as ``.npz``; mirror a right hand to the left.

File layout (``np.savez_compressed``): ``v_template`` (V,3), ``shapedirs``
(V,3,S), optional ``posedirs`` (V,3,135), ``J_regressor`` (16,V), ``weights``
(V,16), ``faces`` (F,3) int32, ``parents`` (16,), ``hand`` and ``name`` (0-d
strings), one ``group_<name>`` int32 array per vertex group, optional
``hands_components`` (45,45) and ``hands_mean`` (45,). Floats are stored as
float64: the arrays are small and a regenerated model compares exactly.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import (
    JOINT_PARENTS,
    NUM_JOINTS,
    NUM_POSE_FEATURES,
    PULP_GROUPS,
    TIP_GROUPS,
    HandModelData,
)

_GROUP_PREFIX = "group_"
_REQUIRED = ("v_template", "shapedirs", "J_regressor", "weights", "faces", "parents", "hand")

OPEN_MODEL_PATH = Path(__file__).resolve().parent.parent / "data" / "open_hand_right.npz"
"""The shipped open right-hand model."""


def save_model_npz(data: HandModelData, path: str | Path) -> None:
    """Write ``data`` to ``path`` (compressed npz, layout in the module docstring)."""
    arrays: dict[str, np.ndarray] = {
        "v_template": np.asarray(data.v_template, dtype=np.float64),
        "shapedirs": np.asarray(data.shapedirs, dtype=np.float64),
        "J_regressor": np.asarray(data.J_regressor, dtype=np.float64),
        "weights": np.asarray(data.weights, dtype=np.float64),
        "faces": np.asarray(data.faces, dtype=np.int32),
        "parents": np.asarray(data.parents, dtype=np.int32),
        "hand": np.array(HandSide.parse(data.hand).value),
        "name": np.array(data.name),
    }
    if data.posedirs is not None:
        arrays["posedirs"] = np.asarray(data.posedirs, dtype=np.float64)
    if data.hands_components is not None:
        arrays["hands_components"] = np.asarray(data.hands_components, dtype=np.float64)
    if data.hands_mean is not None:
        arrays["hands_mean"] = np.asarray(data.hands_mean, dtype=np.float64)
    for name, idx in data.vertex_groups.items():
        arrays[_GROUP_PREFIX + name] = np.asarray(idx, dtype=np.int32)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def _check(cond: bool, path: Path, key: str, what: str) -> None:
    if not cond:
        raise ValueError(f"{path}: key {key!r}: {what}")


def load_model_npz(path: str | Path) -> HandModelData:
    """Read a model written by ``save_model_npz``; raises ``ValueError`` naming the file and key."""
    path = Path(path)
    try:
        npz = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npz model ({exc})") from exc
    with npz:
        missing = [k for k in _REQUIRED if k not in npz.files]
        if missing:
            raise ValueError(f"{path}: missing key(s) {', '.join(missing)}")
        a = {k: npz[k] for k in npz.files}
    v = a["v_template"]
    _check(v.ndim == 2 and v.shape[1] == 3 and v.shape[0] > 0, path, "v_template", f"expected (V, 3), got {v.shape}")
    n = v.shape[0]
    s = a["shapedirs"]
    _check(s.ndim == 3 and s.shape[:2] == (n, 3), path, "shapedirs", f"expected ({n}, 3, S), got {s.shape}")
    posedirs = a.get("posedirs")
    if posedirs is not None:
        expected = (n, 3, NUM_POSE_FEATURES)
        _check(posedirs.shape == expected, path, "posedirs", f"expected {expected}, got {posedirs.shape}")
    reg = a["J_regressor"]
    _check(reg.shape == (NUM_JOINTS, n), path, "J_regressor", f"expected ({NUM_JOINTS}, {n}), got {reg.shape}")
    _check(bool(np.allclose(reg.sum(1), 1.0, atol=1e-6)), path, "J_regressor", "rows must sum to 1")
    w = a["weights"]
    _check(w.shape == (n, NUM_JOINTS), path, "weights", f"expected ({n}, {NUM_JOINTS}), got {w.shape}")
    _check(bool(np.allclose(w.sum(1), 1.0, atol=1e-6)), path, "weights", "rows must sum to 1")
    f = a["faces"]
    _check(f.ndim == 2 and f.shape[1] == 3, path, "faces", f"expected (F, 3), got {f.shape}")
    _check(f.size == 0 or (f.min() >= 0 and f.max() < n), path, "faces", f"indices must lie in [0, {n})")
    parents = a["parents"]
    _check(np.array_equal(parents, JOINT_PARENTS), path, "parents", "must be the MANO tree")
    for k in ("v_template", "shapedirs", "J_regressor", "weights"):
        _check(bool(np.all(np.isfinite(a[k]))), path, k, "contains non-finite values")
    try:
        hand = HandSide.parse(str(a["hand"]))
    except ValueError as exc:
        raise ValueError(f"{path}: key 'hand': {exc}") from None
    groups = {k[len(_GROUP_PREFIX) :]: a[k].astype(np.int64) for k in sorted(a) if k.startswith(_GROUP_PREFIX)}
    for g in TIP_GROUPS + PULP_GROUPS:
        _check(g in groups and len(groups[g]) > 0, path, _GROUP_PREFIX + g, "required vertex group missing or empty")
    for g, idx in groups.items():
        _check(bool(np.all((idx >= 0) & (idx < n))), path, _GROUP_PREFIX + g, f"indices must lie in [0, {n})")
    return HandModelData(
        hand=hand,
        v_template=v.astype(np.float64),
        shapedirs=s.astype(np.float64),
        posedirs=None if posedirs is None else posedirs.astype(np.float64),
        J_regressor=reg.astype(np.float64),
        weights=w.astype(np.float64),
        faces=f.astype(np.int64),
        parents=parents.astype(np.int64),
        vertex_groups=groups,
        hands_components=a.get("hands_components"),
        hands_mean=a.get("hands_mean"),
        name=str(a.get("name", "")),
        source=str(path),
    )


_MIRROR = np.array([-1.0, 1.0, 1.0])
# Pose feature (R - I) of joint j, entry (a, b), mirrors with sign s_a * s_b.
_FEATURE_SIGN = np.tile(np.outer(_MIRROR, _MIRROR).ravel(), NUM_JOINTS - 1)


def mirror_model(data: HandModelData) -> HandModelData:
    """The x-mirror of ``data``: the other hand, same vertex/joint order, faces re-wound.

    A pose of the mirrored model corresponds to the original pose with its
    axis-angle y and z components negated; posedirs are re-signed so that the
    correctives mirror with the pose features.
    """
    posedirs = None
    if data.posedirs is not None:
        posedirs = data.posedirs * _MIRROR[None, :, None] * _FEATURE_SIGN[None, None, :]
    other = HandSide.LEFT if HandSide.parse(data.hand) is HandSide.RIGHT else HandSide.RIGHT
    return HandModelData(
        hand=other,
        v_template=data.v_template * _MIRROR,
        shapedirs=data.shapedirs * _MIRROR[None, :, None],
        posedirs=posedirs,
        J_regressor=data.J_regressor.copy(),
        weights=data.weights.copy(),
        faces=data.faces[:, ::-1].copy(),
        parents=data.parents.copy(),
        vertex_groups={k: v.copy() for k, v in data.vertex_groups.items()},
        hands_components=data.hands_components,
        hands_mean=data.hands_mean,
        name=data.name,
        source=f"mirror of {data.source}" if data.source else "mirror",
    )


@functools.lru_cache(maxsize=2)
def _load_open(hand: HandSide) -> HandModelData:
    right = load_model_npz(OPEN_MODEL_PATH)
    right = dataclasses.replace(right, source="builtin")
    return right if hand is HandSide.RIGHT else mirror_model(right)


def load_open_model(hand: HandSide | str = "right") -> HandModelData:
    """The shipped open model for ``hand`` (cached; the left hand is the mirror of the right).

    The arrays are shared between callers: treat them as read-only.
    """
    return _load_open(HandSide.parse(hand))
