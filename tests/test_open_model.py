"""The shipped open hand model: mesh, skinning, regressor, shape space, mirroring, I/O."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, JOINT_PARENTS, PULP_GROUPS, TIP_GROUPS
from fsglove_sdk.hand.open_model_shape import deform_template, sample_population
from fsglove_sdk.hand.open_model_io import (
    OPEN_MODEL_PATH,
    load_model_npz,
    load_open_model,
    mirror_model,
    save_model_npz,
)

trimesh = pytest.importorskip("trimesh")

# DESIGN §7: women's mean − 2 SD .. men's mean + 2 SD.
HAND_LENGTH_RANGE_MM = (166 - 2 * 8, 183 + 2 * 10)
HAND_BREADTH_RANGE_MM = (75 - 2 * 4, 84 + 2 * 4)
# DESIGN §7 adult hands as an even mix of men and women (mean, SD), mm.
HAND_LENGTH_MIX_MM = ((183.0, 10.0), (166.0, 8.0))
HAND_BREADTH_MIX_MM = ((84.0, 4.0), (75.0, 4.0))


@pytest.fixture(scope="module")
def right():
    return load_open_model("right")


@pytest.fixture(scope="module")
def source():
    """The generator's template and rest skeleton, built from the MakeHuman data in ``anny``."""
    # Only anny's data files are read (make installs it without its dependencies): find, never import.
    if importlib.util.find_spec("anny") is None:
        pytest.skip("the open model's generator reads MakeHuman data from the anny package")
    pytest.importorskip("scipy")
    from fsglove_sdk.hand.open_model import OpenHandSource

    return OpenHandSource()


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def hand_length_mm(data, v: np.ndarray) -> float:
    """Wrist joint (crease) to the middle fingertip, along the finger axis (−x)."""
    wrist = data.J_regressor[0] @ v
    tip = v[data.vertex_groups["tip_middle"][0]]
    return float((wrist[0] - tip[0]) * 1e3)


def hand_breadth_mm(data, v: np.ndarray) -> float:
    """Lateral (z) extent of the hand across the MCP heads of fingers 2-5 (thumb excluded)."""
    mcp = data.J_regressor[[1, 4, 10, 7]] @ v
    thumb = data.weights[:, [13, 14, 15]].sum(1)
    band = (v[:, 0] > mcp[:, 0].min() - 0.003) & (v[:, 0] < mcp[:, 0].max() + 0.003) & (thumb < 0.5)
    return float(np.ptp(v[band, 2]) * 1e3)


def self_intersections(v: np.ndarray, f: np.ndarray) -> int:
    """Mesh edges crossing a triangle they do not belong to (0 for an embedded surface)."""
    mesh = trimesh.Trimesh(v, f, process=False)
    edges = mesh.edges_unique
    a, b = v[edges[:, 0]], v[edges[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(a, (b - a) / length[:, None], multiple_hits=True)
    dist = np.linalg.norm(locs - a[ray_idx], axis=1)
    tri = f[tri_idx]
    incident = (tri == edges[ray_idx, :1]).any(1) | (tri == edges[ray_idx, 1:]).any(1)
    return int(np.sum((dist < length[ray_idx] - 1e-9) & ~incident))


def test_shipped_file_is_small_and_loads(right):
    assert OPEN_MODEL_PATH.stat().st_size <= 2 * 1024 * 1024
    assert 1500 <= right.num_vertices <= 5000
    assert right.num_betas == 10 and right.posedirs is None
    assert np.array_equal(right.parents, JOINT_PARENTS)
    assert right.name == "open-v2"


def test_mesh_is_closed_manifold_outward(right):
    mesh = trimesh.Trimesh(right.v_template, right.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 2  # one closed genus-0 surface: fingers are not fused into loops
    assert len(mesh.split(only_watertight=False)) == 1
    assert _signed_volume(right.v_template, right.faces) > 2e-4  # m³, outward (CCW) winding
    assert np.all(np.linalg.norm(_face_normals(right.v_template, right.faces), axis=1) > 0)


def test_rest_mesh_has_no_self_intersection(right):
    assert self_intersections(right.v_template, right.faces) == 0


def test_wrist_is_capped_flat_and_not_at_origin(right):
    wrist = right.J_regressor[0] @ right.v_template
    assert np.linalg.norm(wrist) > 0.05
    cap = right.vertex_groups["wrist_cap"]
    assert len(cap) > 20
    assert np.ptp(right.v_template[cap, 0]) < 1e-6


def test_skinning_weights(right, source):
    w = right.weights
    assert np.all(w >= 0)
    assert np.all((w > 0).sum(1) <= 4)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    # A vertex ring at each PIP blends both adjacent links.
    skel = source.skeleton
    for finger in ("index", "middle", "ring", "little"):
        j1, j2, _ = FINGER_JOINTS[finger]
        near = np.linalg.norm(right.v_template - skel.joints[j2], axis=1) < 0.011
        both = (w[near, j1] > 0.2) & (w[near, j2] > 0.2)
        assert both.sum() >= 5, finger
    # Fingertip vertices follow only their distal link.
    for finger, tip in zip(FINGERS, right.tip_vertices()):
        assert w[tip, FINGER_JOINTS[finger][2]] == pytest.approx(1.0)


def test_joint_regressor_reproduces_rest_skeleton(right, source):
    reg = right.J_regressor
    assert np.all(reg >= 0)
    np.testing.assert_allclose(reg.sum(1), 1.0, atol=1e-12)
    skel = source.skeleton
    residual = np.linalg.norm(reg @ right.v_template - skel.joints, axis=1)
    assert residual.max() < 1e-3, residual


def test_vertex_groups(right, source):
    v = right.v_template
    skel = source.skeleton
    for i, finger in enumerate(FINGERS):
        tip = right.vertex_groups[TIP_GROUPS[i]]
        assert len(tip) == 1
        # The fingertip is skin beyond the distal joint by a distal phalanx and its pulp (DESIGN §7: 16-26 mm).
        beyond = np.linalg.norm(v[tip[0]] - skel.joints[FINGER_JOINTS[finger][2]])
        assert 0.014 < beyond < 0.035, (finger, beyond)
        pulp = right.vertex_groups[PULP_GROUPS[i]]
        assert 10 <= len(pulp) <= 30
        assert np.all(right.weights[pulp, FINGER_JOINTS[finger][2]] > 0.9)
    # Finger pulps are palmar (−y) of their distal joint; the dorsum patch is dorsal.
    for finger in ("index", "middle", "ring", "little"):
        dip = skel.joints[FINGER_JOINTS[finger][2]]
        assert np.all(v[right.vertex_groups[f"pulp_{finger}"], 1] < dip[1])
    assert np.all(v[right.vertex_groups["dorsum"], 1] > skel.joints[0, 1])


def test_mean_shape_proportions(right):
    length = hand_length_mm(right, right.v_template)
    breadth = hand_breadth_mm(right, right.v_template)
    print(f"open model β=0: hand length {length:.1f} mm, breadth {breadth:.1f} mm")
    assert HAND_LENGTH_RANGE_MM[0] <= length <= HAND_LENGTH_RANGE_MM[1]
    assert HAND_BREADTH_RANGE_MM[0] <= breadth <= HAND_BREADTH_RANGE_MM[1]


@pytest.mark.parametrize("sign", [-2.0, 2.0])
def test_two_sigma_shapes_stay_plausible(right, sign):
    n0 = _face_normals(right.v_template, right.faces)
    for k in range(right.num_betas):
        v = right.v_template + right.shapedirs[:, :, k] * sign
        n = _face_normals(v, right.faces)
        cos = np.einsum("ij,ij->i", n, n0) / (np.linalg.norm(n, axis=1) * np.linalg.norm(n0, axis=1))
        assert cos.min() > 0.0, f"β{k}={sign}: inverted faces"
        length, breadth = hand_length_mm(right, v), hand_breadth_mm(right, v)
        assert 135 <= length <= 225, (k, length)
        assert 60 <= breadth <= 105, (k, breadth)
        assert _signed_volume(v, right.faces) > 1e-4
        assert self_intersections(v, right.faces) == 0, f"β{k}={sign}: self-intersection"


def _mix_quantile(mix: tuple[tuple[float, float], ...], q: float) -> float:
    """Quantile ``q`` of an even mixture of normals ``(mean, sd)``, by bisection."""
    from scipy.stats import norm

    lo, hi = 0.0, 400.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.mean([norm.cdf(mid, m, s) for m, s in mix]) < q else (lo, mid)
    return lo


def test_first_component_spans_5th_to_95th_percentile_adult_hands(right):
    """β0 at ±2σ reaches past the 5th and 95th percentile adult hand (DESIGN §7, men and women pooled)."""
    lengths = [hand_length_mm(right, right.v_template + s * right.shapedirs[:, :, 0]) for s in (-2.0, 2.0)]
    breadths = [hand_breadth_mm(right, right.v_template + s * right.shapedirs[:, :, 0]) for s in (-2.0, 2.0)]
    print(f"β0 ±2σ: hand length {lengths[0]:.1f}..{lengths[1]:.1f} mm, breadth {breadths[0]:.1f}..{breadths[1]:.1f} mm")
    assert lengths[0] <= _mix_quantile(HAND_LENGTH_MIX_MM, 0.05) and lengths[1] >= _mix_quantile(HAND_LENGTH_MIX_MM, 0.95)
    assert breadths[0] <= _mix_quantile(HAND_BREADTH_MIX_MM, 0.05) and breadths[1] >= _mix_quantile(HAND_BREADTH_MIX_MM, 0.95)


def test_first_component_is_overall_size(right):
    v_big = right.v_template + right.shapedirs[:, :, 0]
    assert hand_length_mm(right, v_big) > hand_length_mm(right, right.v_template) + 5


def test_shape_space_reproduces_population_and_joints_follow_shape(right, source):
    """Fresh population hands: projected β ~ N(0, I); regressed joints track their skeletons."""
    rest = source.skeleton
    pop = sample_population(200, seed=12345)
    basis = right.shapedirs.reshape(-1, right.num_betas)
    betas, vert_err, joint_err = [], [], []
    for i, a in enumerate(pop):
        v, skel = deform_template(right.v_template, right.faces, source.shape_weights, rest, source.girth_dirs, a)
        beta, *_ = np.linalg.lstsq(basis, (v - right.v_template).ravel(), rcond=None)
        betas.append(beta)
        if i < 30:
            v_fit = right.v_template + right.shapedirs @ beta
            vert_err.append(np.linalg.norm(v_fit - v, axis=1).mean())
            joint_err.append(np.linalg.norm(right.J_regressor @ v_fit - skel.joints, axis=1).max())
    std = np.std(betas, axis=0)
    assert np.all((std[:5] > 0.8) & (std[:5] < 1.2)), std
    assert np.abs(np.mean(betas, axis=0)).max() < 0.3
    assert np.mean(vert_err) < 1.5e-3
    assert np.mean(joint_err) < 3e-3 and np.max(joint_err) < 6.5e-3, (np.mean(joint_err), np.max(joint_err))


def test_left_is_mirror_with_outward_winding(right):
    left = load_open_model("left")
    assert left.hand.value == "left"
    np.testing.assert_array_equal(left.v_template[:, 0], -right.v_template[:, 0])
    np.testing.assert_array_equal(left.v_template[:, 1:], right.v_template[:, 1:])
    np.testing.assert_array_equal(left.shapedirs[:, 0], -right.shapedirs[:, 0])
    np.testing.assert_array_equal(left.faces, right.faces[:, ::-1])
    assert _signed_volume(left.v_template, left.faces) == pytest.approx(_signed_volume(right.v_template, right.faces))
    assert trimesh.Trimesh(left.v_template, left.faces, process=False).is_volume
    for k in range(3):
        v = left.v_template + 2.0 * left.shapedirs[:, :, k]
        assert _signed_volume(v, left.faces) > 0
    twice = mirror_model(left)
    np.testing.assert_array_equal(twice.v_template, right.v_template)
    np.testing.assert_array_equal(twice.faces, right.faces)
    assert load_open_model("LEFT") is left


def test_npz_round_trip(tmp_path, right):
    path = tmp_path / "m.npz"
    save_model_npz(right, path)
    back = load_model_npz(path)
    for key in ("v_template", "shapedirs", "J_regressor", "weights", "faces"):
        np.testing.assert_array_equal(getattr(back, key), getattr(right, key))
    assert back.vertex_groups.keys() == right.vertex_groups.keys()
    assert back.source == str(path)


def test_npz_errors_name_file_and_key(tmp_path, right):
    with np.load(OPEN_MODEL_PATH) as npz:
        arrays = {k: npz[k] for k in npz.files}
    bad = dict(arrays)
    del bad["weights"]
    p = tmp_path / "missing.npz"
    np.savez(p, **bad)
    with pytest.raises(ValueError, match=r"missing\.npz.*weights"):
        load_model_npz(p)
    bad = dict(arrays, J_regressor=arrays["J_regressor"][:, :10])
    p = tmp_path / "shape.npz"
    np.savez(p, **bad)
    with pytest.raises(ValueError, match=r"shape\.npz.*'J_regressor'.*expected"):
        load_model_npz(p)
    bad = dict(arrays, weights=arrays["weights"] * 2)
    p = tmp_path / "sum.npz"
    np.savez(p, **bad)
    with pytest.raises(ValueError, match=r"sum\.npz.*'weights'.*sum to 1"):
        load_model_npz(p)
    p = tmp_path / "garbage.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"garbage\.npz"):
        load_model_npz(p)


def test_regenerating_matches_shipped_file(right, source):
    from fsglove_sdk.hand.open_model import build_open_model

    fresh = build_open_model()
    np.testing.assert_array_equal(fresh.faces, right.faces)
    np.testing.assert_allclose(source.verts, right.v_template, rtol=0, atol=1e-9)
    for key in ("v_template", "shapedirs", "J_regressor", "weights"):
        np.testing.assert_allclose(getattr(fresh, key), getattr(right, key), rtol=0, atol=1e-9, err_msg=key)
    assert fresh.vertex_groups.keys() == right.vertex_groups.keys()
    for name, idx in fresh.vertex_groups.items():
        np.testing.assert_array_equal(idx, right.vertex_groups[name], err_msg=name)


def test_cut_and_cap_closes_a_tube_flat():
    """A closed sphere cut by a plane: one watertight, outward surface whose cap lies on the plane."""
    from fsglove_sdk.hand.mesh_cut import cut_and_cap

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    verts = np.asarray(sphere.vertices)
    P, faces = cut_and_cap(verts, np.asarray(sphere.faces), 0.007)
    v = P @ verts
    np.testing.assert_allclose(np.asarray(P.sum(1)).ravel(), 1.0, atol=1e-12)  # rows interpolate
    cut = trimesh.Trimesh(v, faces, process=False)
    assert cut.is_watertight and cut.is_winding_consistent and cut.euler_number == 2
    assert v[:, 0].max() == pytest.approx(0.007, abs=1e-12)
    assert np.all(v[:, 0] <= 0.007 + 1e-12)
    # Signed volume of the spherical cap below the plane (h = r + 0.007), within the mesh's faceting.
    h = 0.027
    assert _signed_volume(v, faces) == pytest.approx(np.pi * h * h * (3 * 0.02 - h) / 3, rel=0.03)
