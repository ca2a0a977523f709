"""The chumpy-free MANO loader on synthetic MANO-structured pickles, and model resolution."""

from __future__ import annotations

import os
import pickle
import pickletools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import (
    MANO_DIR_ENV,
    MANO_TIP_VERTICES,
    PULP_GROUPS,
    TIP_GROUPS,
    ManoFormatError,
    describe_model,
    find_mano_file,
    load_hand_model,
    load_mano,
)
from fsglove_sdk.hand.mano_loader import PULP_RADIUS_M, read_mano_pickle

sys.path.insert(0, str(Path(__file__).parent))
from mano_synthetic import mano_pickle_bytes, synthetic_arrays, write_synthetic_mano  # noqa: E402


@pytest.fixture
def synthetic(tmp_path: Path):
    return write_synthetic_mano(tmp_path / "MANO_RIGHT.pkl")


def _globals_in(data: bytes) -> set[str]:
    return {arg for op, arg, _ in pickletools.genops(data) if op.name == "GLOBAL"}


def test_synthetic_pickle_has_mano_structure_and_leaves_no_stand_in_modules(synthetic) -> None:
    names = _globals_in(synthetic.path.read_bytes())
    assert {"chumpy.ch Ch", "chumpy.reordering Select", "scipy.sparse.csc csc_matrix"} <= names
    assert "numpy.core.multiarray _reconstruct" in names
    assert not [m for m in sys.modules if m.startswith("chumpy")]
    # scipy itself may have been imported by other tests; only the builder's stand-in (no file) must be gone.
    assert getattr(sys.modules.get("scipy.sparse.csc"), "__file__", "real or absent") is not None
    # Not loadable by a plain unpickler without chumpy: the loader is what makes it work.
    with pytest.raises(ModuleNotFoundError, match="chumpy"):
        pickle.loads(synthetic.path.read_bytes(), encoding="latin1")


def test_loader_recovers_every_array(synthetic) -> None:
    model = load_mano(synthetic.path, tip_vertices=synthetic.tip_vertices)
    truth = synthetic.arrays
    assert model.name == "mano" and model.hand is HandSide.RIGHT and model.source == str(synthetic.path)
    assert model.num_vertices == 60 and model.num_betas == 10
    for attribute, key in (
        ("v_template", "v_template"),
        ("shapedirs", "shapedirs"),
        ("posedirs", "posedirs"),
        ("J_regressor", "J_regressor"),
        ("weights", "weights"),
        ("faces", "f"),
        ("hands_components", "hands_components"),
        ("hands_mean", "hands_mean"),
    ):
        value = getattr(model, attribute)
        np.testing.assert_array_equal(value, truth[key], err_msg=attribute)
    assert model.faces.dtype == np.int64 and model.v_template.dtype == np.float64
    np.testing.assert_allclose(model.J_regressor.sum(axis=1), 1.0, atol=1e-12)
    raw = read_mano_pickle(synthetic.path)
    assert raw["bs_style"] == "lbs" and raw["bs_type"] == "lrotmin"
    np.testing.assert_array_equal(raw["J"], truth["J"])


def test_tip_and_pulp_groups(synthetic) -> None:
    model = load_mano(synthetic.path, tip_vertices=synthetic.tip_vertices)
    np.testing.assert_array_equal(model.tip_vertices(), list(synthetic.tip_vertices.values()))
    v = synthetic.arrays["v_template"]
    for tip_group, pulp_group in zip(TIP_GROUPS, PULP_GROUPS):
        tip = int(model.vertex_groups[tip_group][0])
        expected = np.flatnonzero(np.linalg.norm(v - v[tip], axis=1) <= PULP_RADIUS_M)
        np.testing.assert_array_equal(model.vertex_groups[pulp_group], expected)
        assert tip in model.vertex_groups[pulp_group]
    wide = load_mano(synthetic.path, tip_vertices=synthetic.tip_vertices, pulp_radius=0.05)
    assert all(len(wide.vertex_groups[g]) > len(model.vertex_groups[g]) for g in PULP_GROUPS)


def test_hand_comes_from_file_name_or_argument(tmp_path: Path) -> None:
    left = write_synthetic_mano(tmp_path / "MANO_LEFT.pkl")
    assert load_mano(left.path, tip_vertices=left.tip_vertices).hand is HandSide.LEFT
    with pytest.raises(ManoFormatError, match="left hand but hand='right'"):
        load_mano(left.path, hand="right", tip_vertices=left.tip_vertices)
    plain = write_synthetic_mano(tmp_path / "hand_model.pkl")
    with pytest.raises(ManoFormatError, match="names no hand"):
        load_mano(plain.path, tip_vertices=plain.tip_vertices)
    assert load_mano(plain.path, hand="left", tip_vertices=plain.tip_vertices).hand is HandSide.LEFT


def test_default_tip_vertices_need_a_mano_sized_mesh(synthetic) -> None:
    with pytest.raises(ManoFormatError, match=r"thumb tip vertex 744 is out of range for a model of 60 vertices"):
        load_mano(synthetic.path)


def _mutated(tmp_path: Path, mutate) -> Path:
    return write_synthetic_mano(tmp_path / "MANO_RIGHT.pkl", mutate=mutate).path


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda a: a.update(shapedirs=a["shapedirs"][:, :, :9]),
            "key 'shapedirs' has shape (60, 3, 9); expected (60, 3, 10)",
        ),
        (lambda a: a.pop("posedirs"), "missing key(s) 'posedirs'"),
        (lambda a: a.update(weights=a["weights"][:-1]), "key 'weights' has shape (59, 16); expected (60, 16)"),
        (lambda a: a.update(J_regressor=a["J_regressor"] * 2), "key 'J_regressor' row 0 sums to 2"),
        (lambda a: a["v_template"].__setitem__((3, 1), np.nan), "key 'v_template' holds non-finite values"),
        (lambda a: a.update(f=a["f"].astype(float)), "key 'f' has dtype float64; expected integers"),
        (lambda a: a["f"].__setitem__((0, 0), 60), "key 'f' indexes vertices 0..60; the model has 60"),
        (lambda a: a["kintree_table"].__setitem__((0, 5), 3), "key 'kintree_table' describes parents"),
        (lambda a: a.update(hands_mean=np.zeros(44)), "key 'hands_mean' has shape (44,); expected (45,)"),
        (lambda a: a.update(v_template=a["v_template"][:, :2]), "key 'v_template' has shape (60, 2); expected (V, 3)"),
    ],
)
def test_invalid_models_are_named(tmp_path: Path, mutate, message: str) -> None:
    path = _mutated(tmp_path, mutate)
    with pytest.raises(ManoFormatError) as info:
        load_mano(path, tip_vertices={"thumb": 0, "index": 1, "middle": 2, "ring": 3, "little": 4})
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_truncated_garbage_and_foreign_pickles(tmp_path: Path, synthetic) -> None:
    data = synthetic.path.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 1):
        truncated = tmp_path / "MANO_RIGHT_cut.pkl"
        truncated.write_bytes(data[:cut])
        with pytest.raises(ManoFormatError, match="MANO_RIGHT_cut.pkl: "):
            load_mano(truncated)
    text = tmp_path / "MANO_RIGHT_text.pkl"
    text.write_text("v_template = [1, 2, 3]\n")
    with pytest.raises(ManoFormatError, match="not a readable MANO pickle"):
        load_mano(text)
    listing = tmp_path / "MANO_RIGHT_list.pkl"
    listing.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    with pytest.raises(ManoFormatError, match="holds a list; expected a dict"):
        load_mano(listing)
    empty = tmp_path / "MANO_RIGHT_empty.pkl"
    empty.write_bytes(b"")
    with pytest.raises(ManoFormatError, match="truncated"):
        load_mano(empty)
    with pytest.raises(FileNotFoundError):
        load_mano(tmp_path / "MANO_RIGHT_missing.pkl")


class _Remove:
    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (os.remove, (str(self.path),))


def test_foreign_globals_are_refused_before_anything_runs(tmp_path: Path) -> None:
    victim = tmp_path / "keep.txt"
    victim.write_text("still here")
    evil = tmp_path / "MANO_RIGHT.pkl"
    evil.write_bytes(pickle.dumps({"v_template": _Remove(victim)}, protocol=2))
    with pytest.raises(ManoFormatError, match=r"refusing to unpickle global '(posix|nt|os)\.(remove|unlink)'"):
        load_mano(evil)
    assert victim.read_text() == "still here"
    unsupported = tmp_path / "MANO_LEFT.pkl"
    arrays = synthetic_arrays()
    unsupported.write_bytes(mano_pickle_bytes(arrays).replace(b"chumpy.reordering\nSelect", b"chumpy.ch_ops\nadd\n\n\n\n"))
    with pytest.raises(ManoFormatError, match="'chumpy.ch_ops.add'"):
        load_mano(unsupported)


def test_resolution_precedence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    file_dir, arg_dir, env_dir = (tmp_path / n for n in ("file", "arg", "env"))
    for d in (file_dir, arg_dir, env_dir):
        d.mkdir()
        write_synthetic_mano(d / "MANO_RIGHT.pkl")
    monkeypatch.setenv(MANO_DIR_ENV, str(env_dir))
    assert find_mano_file("right", file_dir / "MANO_RIGHT.pkl", arg_dir) == file_dir / "MANO_RIGHT.pkl"
    assert find_mano_file("right", None, arg_dir) == arg_dir / "MANO_RIGHT.pkl"
    assert find_mano_file("right") == env_dir / "MANO_RIGHT.pkl"
    with pytest.raises(FileNotFoundError, match=rf"\${MANO_DIR_ENV} is .*MANO_LEFT.pkl does not exist"):
        find_mano_file("left")
    with pytest.raises(FileNotFoundError, match="MANO file not found"):
        find_mano_file("right", tmp_path / "nope.pkl")
    monkeypatch.setenv(MANO_DIR_ENV, "")
    assert find_mano_file("right") is None


def test_load_hand_model_falls_back_to_the_open_model(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MANO_DIR_ENV, raising=False)
    model = load_hand_model("left")
    assert model.name != "mano" and model.hand is HandSide.LEFT
    info = describe_model(model)
    assert info["kind"] == "open" and info["vertices"] == model.num_vertices and info["betas"] == model.num_betas
    lengths = info["hand_length_m"]
    assert 0.14 < lengths["beta0=0"] < 0.23
    assert lengths["beta0=-2"] != pytest.approx(lengths["beta0=+2"], abs=1e-3)


def test_describe_model_hand_length_is_the_rest_wrist_to_middle_tip(synthetic) -> None:
    model = load_mano(synthetic.path, tip_vertices=synthetic.tip_vertices)
    info = describe_model(model)
    a = synthetic.arrays
    for key, beta0 in (("beta0=-2", -2.0), ("beta0=0", 0.0), ("beta0=+2", 2.0)):
        shaped = a["v_template"] + beta0 * a["shapedirs"][:, :, 0]
        expected = np.linalg.norm(shaped[synthetic.tip_vertices["middle"]] - a["J_regressor"][0] @ shaped)
        assert info["hand_length_m"][key] == pytest.approx(expected, abs=1e-12)
    assert info["kind"] == "MANO" and info["source"] == str(synthetic.path) and info["faces"] == 120


def test_hand_package_import_stays_torch_free() -> None:
    code = "import sys, fsglove_sdk.hand; print(sorted(m for m in ('torch', 'scipy', 'trimesh') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


_MANO_DIR = os.environ.get(MANO_DIR_ENV, "")


@pytest.mark.skipif(
    not (_MANO_DIR and (Path(_MANO_DIR) / "MANO_RIGHT.pkl").is_file()),
    reason=f"${MANO_DIR_ENV} does not hold MANO_RIGHT.pkl",
)
def test_parity_with_official_mano_right() -> None:
    model = load_mano(Path(_MANO_DIR) / "MANO_RIGHT.pkl")
    assert model.num_vertices == 778 and model.faces.shape == (1538, 3) and model.num_betas == 10
    np.testing.assert_allclose(model.J_regressor.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(model.weights.sum(axis=1), 1.0, atol=1e-6)
    v = model.v_template
    wrist = model.J_regressor[0] @ v
    reach = np.linalg.norm(v - wrist, axis=1)
    # Fingertip vertices are the far ends of their fingers: each lies among the
    # vertices farthest from the wrist along its own finger, beyond its DIP joint.
    joints = model.J_regressor @ v
    for finger, dip in (("index", 3), ("middle", 6), ("little", 9), ("ring", 12), ("thumb", 15)):
        tip = MANO_TIP_VERTICES[finger]
        assert reach[tip] > np.linalg.norm(joints[dip] - wrist), finger
        assert np.linalg.norm(v[tip] - joints[dip]) < 0.035, finger
    # Model frame (DESIGN §3): fingers point along −x from the wrist.
    assert v[MANO_TIP_VERTICES["middle"], 0] < wrist[0] - 0.1
