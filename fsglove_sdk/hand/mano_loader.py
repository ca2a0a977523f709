"""Load the official MANO pickles without chumpy or scipy.

``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` are Python-2 pickles of a dict whose
``shapedirs`` is a chumpy expression (``chumpy.reordering.Select`` over a
``chumpy.ch.Ch``), some other arrays may be bare ``Ch`` objects, and whose
``J_regressor`` is a ``scipy.sparse.csc.csc_matrix`` (the old module path).
A restricted unpickler maps exactly those classes to inert stand-ins that only
record their pickled state; every other global is refused, so loading a file
can never run code. The stand-ins are then evaluated to plain numpy arrays,
validated and packed into a ``HandModelData`` (model frame, metres).

The MANO licence forbids redistribution: the SDK never ships MANO data, the
user points at their own copy.
"""

from __future__ import annotations

import _codecs
import copyreg
import importlib
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import (
    FINGERS,
    JOINT_PARENTS,
    MANO_TIP_VERTICES,
    NUM_JOINTS,
    NUM_POSE_FEATURES,
    PULP_GROUPS,
    TIP_GROUPS,
    HandModelData,
)

MANO_NUM_BETAS = 10
PCA_DIM = (NUM_JOINTS - 1) * 3
PULP_RADIUS_M = 0.008
"""Pulp patch radius: vertices within this rest-pose distance of a tip vertex, m."""

REQUIRED_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
_SUM_TOL = 1e-3


class ManoFormatError(ValueError):
    """A file that is not a loadable MANO model; the message names the file and what is wrong."""


class _Pickled:
    """Stand-in that only records the state it was unpickled with."""

    kind = "object"
    state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def _field(self, name: str, where: str) -> Any:
        if not isinstance(self.state, dict) or name not in self.state:
            raise ManoFormatError(f"{where}: pickled {self.kind} has no field {name!r}")
        return self.state[name]


class _ChumpyCh(_Pickled):
    """``chumpy.ch.Ch``: a leaf holding its value in ``x``."""

    kind = "chumpy.ch.Ch"

    def evaluate(self, where: str) -> np.ndarray:
        return _plain(self._field("x", where), where)


class _ChumpySelect(_Pickled):
    """``chumpy.reordering.Select``: ``a.ravel()[idxs].reshape(preferred_shape)``."""

    kind = "chumpy.reordering.Select"

    def evaluate(self, where: str) -> np.ndarray:
        source = _plain(self._field("a", where), where).ravel()
        idxs = np.asarray(self._field("idxs", where))
        if idxs.dtype.kind not in "iu" or (idxs.size and (idxs.min() < 0 or idxs.max() >= source.size)):
            raise ManoFormatError(f"{where}: chumpy Select indices are not valid indices into {source.size} values")
        selected = source[idxs.ravel()]
        shape = self.state.get("preferred_shape") if isinstance(self.state, dict) else None
        return selected if shape is None else _reshape(selected, shape, where)


class _ChumpyReshape(_Pickled):
    """``chumpy.reordering.Reshape``: ``a.reshape(newshape)``."""

    kind = "chumpy.reordering.Reshape"

    def evaluate(self, where: str) -> np.ndarray:
        return _reshape(_plain(self._field("a", where), where), self._field("newshape", where), where)


class _ChumpyTranspose(_Pickled):
    """``chumpy.reordering.transpose``: ``np.transpose(a, axes)``."""

    kind = "chumpy.reordering.transpose"

    def evaluate(self, where: str) -> np.ndarray:
        source = _plain(self._field("a", where), where)
        axes = self.state.get("axes") if isinstance(self.state, dict) else None
        try:
            return np.ascontiguousarray(np.transpose(source, axes))
        except ValueError as exc:
            raise ManoFormatError(f"{where}: chumpy transpose axes {axes!r} do not fit shape {source.shape}") from exc


class _SparseMatrix(_Pickled):
    """``scipy.sparse`` CSC/CSR matrix, densified with plain numpy."""

    compressed_axis = 1
    kind = "scipy.sparse.csc_matrix"

    def evaluate(self, where: str) -> np.ndarray:
        if not isinstance(self.state, dict):
            raise ManoFormatError(f"{where}: pickled {self.kind} has no attribute dict")
        shape = self.state.get("_shape", self.state.get("shape"))
        if shape is None:
            raise ManoFormatError(f"{where}: pickled {self.kind} has no field '_shape'")
        try:
            rows, cols = (int(n) for n in shape)
        except (TypeError, ValueError):
            raise ManoFormatError(f"{where}: sparse matrix shape {shape!r} is not two integers") from None
        data = np.asarray(self._field("data", where), dtype=float).ravel()
        indices = np.asarray(self._field("indices", where)).ravel()
        indptr = np.asarray(self._field("indptr", where)).ravel()
        n_major, n_minor = (cols, rows) if self.compressed_axis == 1 else (rows, cols)
        if (
            indptr.dtype.kind not in "iu"
            or indices.dtype.kind not in "iu"
            or indptr.size != n_major + 1
            or indptr[0] != 0
            or np.any(np.diff(indptr) < 0)
            or indptr[-1] != data.size
            or indices.size != data.size
            or (indices.size and (indices.min() < 0 or indices.max() >= n_minor))
        ):
            raise ManoFormatError(f"{where}: sparse matrix index arrays are inconsistent with shape {(rows, cols)}")
        major = np.repeat(np.arange(n_major), np.diff(indptr))
        dense = np.zeros((rows, cols))
        # Duplicate entries add up, as scipy's toarray() does.
        if self.compressed_axis == 1:
            np.add.at(dense, (indices, major), data)
        else:
            np.add.at(dense, (major, indices), data)
        return dense


class _SparseCsr(_SparseMatrix):
    compressed_axis = 0
    kind = "scipy.sparse.csr_matrix"


def _numpy_multiarray() -> Any:
    try:
        return importlib.import_module("numpy._core.multiarray")
    except ImportError:
        return importlib.import_module("numpy.core.multiarray")


def _allowed_globals() -> dict[tuple[str, str], Any]:
    multiarray = _numpy_multiarray()
    allowed: dict[tuple[str, str], Any] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        ("copy_reg", "_reconstructor"): copyreg._reconstructor,
        ("copyreg", "_reconstructor"): copyreg._reconstructor,
        # Python-3 re-pickles at protocol < 3 carry byte strings through this.
        ("_codecs", "encode"): _codecs.encode,
    }
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = multiarray._reconstruct
        allowed[(module, "scalar")] = multiarray.scalar
    for module in ("__builtin__", "builtins"):
        allowed[(module, "object")] = object
        allowed[(module, "set")] = set
        allowed[(module, "frozenset")] = frozenset
    allowed[("chumpy.ch", "Ch")] = _ChumpyCh
    allowed[("chumpy.reordering", "Select")] = _ChumpySelect
    allowed[("chumpy.reordering", "Reshape")] = _ChumpyReshape
    allowed[("chumpy.reordering", "transpose")] = _ChumpyTranspose
    for module in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse"):
        allowed[(module, "csc_matrix")] = _SparseMatrix
    for module in ("scipy.sparse.csr", "scipy.sparse._csr", "scipy.sparse"):
        allowed[(module, "csr_matrix")] = _SparseCsr
    return allowed


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only the allow-listed globals; anything else is a ``ManoFormatError``."""

    def __init__(self, file: Any, where: str) -> None:
        super().__init__(file, encoding="latin1")
        self._where = where
        self._allowed = _allowed_globals()

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise ManoFormatError(
                f"{self._where}: refusing to unpickle global '{module}.{name}' (not part of a MANO model file)"
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        raise ManoFormatError(f"{self._where}: pickle uses persistent ids; not a MANO model file")


def _plain(value: Any, where: str) -> Any:
    """Evaluate stand-ins to numpy arrays; leave everything else as it is."""
    if isinstance(value, (_ChumpyCh, _ChumpySelect, _ChumpyReshape, _ChumpyTranspose, _SparseMatrix)):
        return np.asarray(value.evaluate(where))
    if isinstance(value, _Pickled):
        raise ManoFormatError(f"{where}: unsupported pickled object")
    return value


def _reshape(array: np.ndarray, shape: Any, where: str) -> np.ndarray:
    try:
        return np.asarray(array).reshape(tuple(int(n) for n in np.atleast_1d(shape)))
    except (TypeError, ValueError):
        raise ManoFormatError(f"{where}: cannot reshape {np.shape(array)} to {shape!r}") from None


def read_mano_pickle(path: str | Path) -> dict[str, Any]:
    """Unpickle a MANO file with the restricted unpickler; chumpy/sparse values become numpy arrays.

    Returns the file's dict, unvalidated (see ``validate_mano_arrays``).
    Raises ``ManoFormatError`` for a truncated or foreign pickle, ``FileNotFoundError``
    when the file does not exist.
    """
    path = Path(path)
    where = str(path)
    with path.open("rb") as fh:
        try:
            raw = _RestrictedUnpickler(fh, where).load()
        except ManoFormatError:
            raise
        except EOFError:
            raise ManoFormatError(f"{where}: pickle is truncated (unexpected end of file)") from None
        except (pickle.UnpicklingError, ValueError, TypeError, AttributeError, KeyError, IndexError) as exc:
            raise ManoFormatError(f"{where}: not a readable MANO pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(raw, dict):
        raise ManoFormatError(f"{where}: pickle holds a {type(raw).__name__}; expected a dict of MANO arrays")
    try:
        return {str(key): _plain(value, f"{where}: key {str(key)!r}") for key, value in raw.items()}
    except RecursionError:
        raise ManoFormatError(f"{where}: pickled chumpy expression refers to itself") from None


def _array(arrays: Mapping[str, Any], key: str, shape: tuple[int, ...], where: str, kind: str = "f") -> np.ndarray:
    value = arrays[key]
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise ManoFormatError(f"{where}: key {key!r} is not an array") from None
    if array.shape != shape:
        raise ManoFormatError(f"{where}: key {key!r} has shape {array.shape}; expected {shape}")
    if kind == "f":
        if array.dtype.kind not in "fiu":
            raise ManoFormatError(f"{where}: key {key!r} has dtype {array.dtype}; expected floating point")
        array = array.astype(np.float64)
        if not np.all(np.isfinite(array)):
            raise ManoFormatError(f"{where}: key {key!r} holds non-finite values")
    elif array.dtype.kind not in "iu":
        raise ManoFormatError(f"{where}: key {key!r} has dtype {array.dtype}; expected integers")
    return array


def validate_mano_arrays(arrays: Mapping[str, Any], where: str) -> dict[str, np.ndarray]:
    """Check keys, shapes, dtypes and invariants of MANO arrays; return them as float64 / int64.

    ``where`` names the source in error messages. Any vertex count ``V`` is accepted,
    as long as every array agrees with ``v_template``'s.
    """
    missing = [key for key in REQUIRED_KEYS if key not in arrays]
    if missing:
        raise ManoFormatError(f"{where}: missing key(s) {', '.join(repr(k) for k in missing)}")
    v_shape = np.shape(arrays["v_template"])
    if len(v_shape) != 2 or v_shape[1] != 3 or v_shape[0] < 1:
        raise ManoFormatError(f"{where}: key 'v_template' has shape {v_shape}; expected (V, 3)")
    n_verts = int(v_shape[0])
    out = {
        "v_template": _array(arrays, "v_template", (n_verts, 3), where),
        "shapedirs": _array(arrays, "shapedirs", (n_verts, 3, MANO_NUM_BETAS), where),
        "posedirs": _array(arrays, "posedirs", (n_verts, 3, NUM_POSE_FEATURES), where),
        "J_regressor": _array(arrays, "J_regressor", (NUM_JOINTS, n_verts), where),
        "weights": _array(arrays, "weights", (n_verts, NUM_JOINTS), where),
        "kintree_table": _array(arrays, "kintree_table", (2, NUM_JOINTS), where, kind="i").astype(np.int64),
    }
    f_shape = np.shape(arrays["f"])
    if len(f_shape) != 2 or f_shape[1] != 3:
        raise ManoFormatError(f"{where}: key 'f' has shape {f_shape}; expected (F, 3)")
    faces = _array(arrays, "f", f_shape, where, kind="i").astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= n_verts):
        raise ManoFormatError(
            f"{where}: key 'f' indexes vertices {faces.min()}..{faces.max()}; the model has {n_verts}"
        )
    out["f"] = faces
    row_sums = out["J_regressor"].sum(axis=1)
    if np.any(np.abs(row_sums - 1.0) > _SUM_TOL):
        bad = int(np.flatnonzero(np.abs(row_sums - 1.0) > _SUM_TOL)[0])
        raise ManoFormatError(f"{where}: key 'J_regressor' row {bad} sums to {row_sums[bad]:.6g}; expected 1")
    weight_sums = out["weights"].sum(axis=1)
    if np.any(np.abs(weight_sums - 1.0) > _SUM_TOL):
        bad = int(np.flatnonzero(np.abs(weight_sums - 1.0) > _SUM_TOL)[0])
        raise ManoFormatError(f"{where}: key 'weights' row {bad} sums to {weight_sums[bad]:.6g}; expected 1")
    kintree = out["kintree_table"]
    if not (np.array_equal(kintree[0, 1:], JOINT_PARENTS[1:]) and np.array_equal(kintree[1], np.arange(NUM_JOINTS))):
        raise ManoFormatError(
            f"{where}: key 'kintree_table' describes parents {kintree[0, 1:].tolist()}; "
            f"expected MANO's {JOINT_PARENTS[1:].tolist()}"
        )
    for key, shape in (("hands_components", (PCA_DIM, PCA_DIM)), ("hands_mean", (PCA_DIM,))):
        if arrays.get(key) is not None:
            out[key] = _array(arrays, key, shape, where)
    return out


def hand_from_file_name(path: str | Path) -> HandSide | None:
    """``RIGHT``/``LEFT`` in a file name (any case), or ``None`` when it names neither or both."""
    stem = Path(path).stem.upper()
    right, left = "RIGHT" in stem, "LEFT" in stem
    if right == left:
        return None
    return HandSide.RIGHT if right else HandSide.LEFT


def pulp_patch(v_template: np.ndarray, tip_vertex: int, radius: float = PULP_RADIUS_M) -> np.ndarray:
    """Vertex indices within ``radius`` m of ``tip_vertex`` in the rest template ``(V, 3)``, sorted.

    A plain ball, not a palmar-only cap: pinch metrics take the minimum distance
    between two patches, so the nail side never wins over the touching pads.
    """
    distance = np.linalg.norm(v_template - v_template[tip_vertex], axis=1)
    return np.flatnonzero(distance <= radius)


def load_mano(
    path: str | Path,
    hand: str | HandSide | None = None,
    tip_vertices: Mapping[str, int] | None = None,
    pulp_radius: float = PULP_RADIUS_M,
) -> HandModelData:
    """Load and validate an official MANO pickle (or one with the same structure).

    Args:
        path: ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` or a file with the same structure.
        hand: Which hand the file holds; default from the file name. A request that
            contradicts the file name is an error.
        tip_vertices: Finger → fingertip vertex index; default ``MANO_TIP_VERTICES``.
        pulp_radius: Radius of the ``pulp_*`` vertex groups around each tip vertex, m.

    Returns:
        ``HandModelData`` named ``"mano"``, float64 arrays in the model frame, metres.
    """
    path = Path(path)
    where = str(path)
    named = hand_from_file_name(path)
    side = HandSide.parse(hand) if hand is not None else named
    if side is None:
        raise ManoFormatError(f"{where}: file name names no hand (RIGHT/LEFT); pass hand='right' or 'left'")
    if named is not None and named != side:
        raise ManoFormatError(f"{where}: file name says a {named.value} hand but hand={side.value!r} was requested")
    arrays = validate_mano_arrays(read_mano_pickle(path), where)
    tips = dict(MANO_TIP_VERTICES if tip_vertices is None else tip_vertices)
    n_verts = arrays["v_template"].shape[0]
    groups: dict[str, np.ndarray] = {}
    for finger, tip_group, pulp_group in zip(FINGERS, TIP_GROUPS, PULP_GROUPS):
        if finger not in tips:
            raise ManoFormatError(f"{where}: no tip vertex given for the {finger}")
        tip = int(tips[finger])
        if not 0 <= tip < n_verts:
            raise ManoFormatError(
                f"{where}: {finger} tip vertex {tip} is out of range for a model of {n_verts} vertices"
                " (pass tip_vertices for a non-MANO mesh)"
            )
        groups[tip_group] = np.array([tip])
        groups[pulp_group] = pulp_patch(arrays["v_template"], tip, pulp_radius)
    return HandModelData(
        hand=side,
        v_template=arrays["v_template"],
        shapedirs=arrays["shapedirs"],
        posedirs=arrays["posedirs"],
        J_regressor=arrays["J_regressor"],
        weights=arrays["weights"],
        faces=arrays["f"],
        parents=JOINT_PARENTS.copy(),
        vertex_groups=groups,
        hands_components=arrays.get("hands_components"),
        hands_mean=arrays.get("hands_mean"),
        name="mano",
        source=where,
    )
