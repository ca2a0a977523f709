"""Build small pickles with the structure of the official MANO files, without MANO data.

The official files are Python-2 pickles (protocol 2): byte strings as
``BINSTRING``, numpy under ``numpy.core.multiarray``, ``shapedirs`` as a
``chumpy.reordering.Select`` over a ``chumpy.ch.Ch`` holding a wider basis,
``weights`` as a bare ``Ch`` and ``J_regressor`` as a
``scipy.sparse.csc.csc_matrix``. The builder defines stand-in classes under
those module names in ``sys.modules`` only while it pickles, and writes strings
and module paths the way Python 2 did, so the loader is exercised on the same
opcode stream without chumpy or scipy.
"""

from __future__ import annotations

import io
import pickle
import struct
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])
TIP_VERTICES = {"thumb": 5, "index": 11, "middle": 17, "ring": 23, "little": 29}
_PY2_MODULES = {"numpy._core.multiarray": "numpy.core.multiarray", "builtins": "__builtin__", "copyreg": "copy_reg"}


@dataclass
class SyntheticMano:
    """Ground truth of a synthetic MANO pickle: the plain arrays it encodes."""

    path: Path
    arrays: dict[str, Any]
    tip_vertices: dict[str, int]


def synthetic_arrays(num_vertices: int = 60, seed: int = 0) -> dict[str, Any]:
    """Plain arrays with MANO's keys, shapes and invariants, for a ``num_vertices`` mesh."""
    rng = np.random.default_rng(seed)
    n = num_vertices
    v_template = rng.uniform(-0.1, 0.1, size=(n, 3))
    regressor = np.zeros((16, n))
    for joint in range(16):
        cols = rng.choice(n, size=4, replace=False)
        regressor[joint, cols] = rng.dirichlet(np.ones(4))
    faces = np.array([rng.choice(n, size=3, replace=False) for _ in range(2 * n)], dtype=np.uint32)
    components, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    kintree = np.vstack([PARENTS, np.arange(16)]).astype(np.int64)
    kintree[0, 0] = 2**32 - 1  # MANO stores the root's parent as uint32 -1
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(scale=0.005, size=(n, 3, 10)),
        "posedirs": rng.normal(scale=0.001, size=(n, 3, 135)),
        "J_regressor": regressor,
        "weights": rng.dirichlet(np.ones(16), size=n),
        "kintree_table": kintree,
        "f": faces,
        "hands_components": components,
        "hands_mean": rng.normal(scale=0.1, size=45),
        "hands_coeffs": rng.normal(size=(8, 45)),
        "J": regressor @ v_template,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


class _Py2Pickler(pickle._Pickler):
    """Writes ``str``/``bytes`` as Python-2 ``BINSTRING`` and Python-2 module paths."""

    def save_bytes(self, obj: bytes) -> None:
        self._write_binstring(obj)
        self.memoize(obj)

    def save_str(self, obj: str) -> None:
        self._write_binstring(obj.encode("latin1"))
        self.memoize(obj)

    def _write_binstring(self, data: bytes) -> None:
        if len(data) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(data)]) + data)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(data)) + data)

    def save_global(self, obj: Any, name: str | None = None) -> None:
        module = getattr(obj, "__module__", None)
        name = name or obj.__qualname__
        module = _PY2_MODULES.get(module, module)
        self.write(pickle.GLOBAL + module.encode() + b"\n" + name.encode() + b"\n")
        self.memoize(obj)

    dispatch = dict(pickle._Pickler.dispatch)
    dispatch[bytes] = save_bytes
    dispatch[str] = save_str
    dispatch[type] = save_global
    dispatch[types.BuiltinFunctionType] = save_global
    dispatch[types.FunctionType] = save_global


def _stand_in_modules() -> dict[str, types.ModuleType]:
    """Module objects named like chumpy's and old scipy's, holding pickle-only stand-ins."""
    ch, reordering, csc = (types.ModuleType(n) for n in ("chumpy.ch", "chumpy.reordering", "scipy.sparse.csc"))

    class Ch:
        def __init__(self, x: np.ndarray) -> None:
            # The attribute set chumpy's __getstate__ leaves after dropping its caches.
            self.__dict__.update(x=x, _dirty_vars=set(), _itr=None, _depends_on_deps={}, _make_dense=False,
                                 _make_sparse=False)

    class Select:
        def __init__(self, a: Any, idxs: np.ndarray, preferred_shape: tuple[int, ...]) -> None:
            self.__dict__.update(a=a, idxs=idxs, preferred_shape=preferred_shape, _dirty_vars={"a"}, _itr=None,
                                 _depends_on_deps={}, _make_dense=False, _make_sparse=False)

    class csc_matrix:  # noqa: N801  (scipy's class name)
        def __init__(self, dense: np.ndarray) -> None:
            rows, cols = np.nonzero(dense.T)
            self.__dict__.update(
                _shape=dense.shape,
                data=dense.T[rows, cols],
                indices=cols.astype(np.int32),
                indptr=np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=dense.shape[1]))]).astype(np.int32),
                maxprint=50,
            )

    for cls, module in ((Ch, ch), (Select, reordering), (csc_matrix, csc)):
        cls.__module__ = module.__name__
        cls.__qualname__ = cls.__name__
        setattr(module, cls.__name__, cls)
    return {m.__name__: m for m in (ch, reordering, csc)}


def _encode(arrays: dict[str, Any], modules: dict[str, types.ModuleType]) -> dict[str, Any]:
    ch, select, csc = modules["chumpy.ch"].Ch, modules["chumpy.reordering"].Select, modules["scipy.sparse.csc"].csc_matrix
    out = dict(arrays)
    shapedirs = np.asarray(arrays["shapedirs"])
    if shapedirs.ndim == 3:
        # MANO's shapedirs selects the first components of a wider stored basis.
        n, d, k = shapedirs.shape
        wide = np.concatenate([shapedirs, np.full((n, d, k), 7.0)], axis=2)
        idxs = np.arange(wide.size).reshape(wide.shape)[:, :, :k].ravel()
        out["shapedirs"] = select(ch(wide), idxs, shapedirs.shape)
    else:
        out["shapedirs"] = ch(shapedirs)
    out["weights"] = ch(np.asarray(arrays["weights"]))
    regressor = np.asarray(arrays["J_regressor"])
    if regressor.ndim == 2:
        out["J_regressor"] = csc(regressor)
    return out


def mano_pickle_bytes(arrays: dict[str, Any]) -> bytes:
    """Protocol-2, Python-2-style pickle of ``arrays`` with MANO's chumpy/sparse wrapping."""
    modules = _stand_in_modules()
    saved = {name: sys.modules.get(name) for name in modules}
    sys.modules.update(modules)
    try:
        buffer = io.BytesIO()
        _Py2Pickler(buffer, protocol=2).dump(_encode(arrays, modules))
        return buffer.getvalue()
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def write_synthetic_mano(
    path: str | Path,
    num_vertices: int = 60,
    seed: int = 0,
    mutate: Callable[[dict[str, Any]], None] | None = None,
) -> SyntheticMano:
    """Write a synthetic MANO-structured pickle; ``mutate`` may edit the arrays first."""
    path = Path(path)
    arrays = synthetic_arrays(num_vertices, seed)
    if mutate is not None:
        mutate(arrays)
    path.write_bytes(mano_pickle_bytes(arrays))
    return SyntheticMano(path=path, arrays=arrays, tip_vertices=dict(TIP_VERTICES))
