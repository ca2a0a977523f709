"""Metrics against analytic ground truth."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from fsglove_sdk import metrics
from fsglove_sdk.hand.model_data import KP_INDEX_TIP, KP_TIPS
from fsglove_sdk.rotations import axis_angle_to_quat, quat_multiply, quat_to_axis_angle

RNG = np.random.default_rng(7)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_joint_angle_error_recovers_known_offset_angle() -> None:
    true = RNG.normal(scale=0.8, size=(5, 16, 3))
    angles = RNG.uniform(0.0, np.pi - 1e-3, size=(5, 16))
    offset = _unit(RNG.normal(size=(5, 16, 3))) * angles[..., None]
    est = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(true), axis_angle_to_quat(offset)))
    err = metrics.joint_angle_error(est, true)
    assert err.shape == (5, 16)
    np.testing.assert_allclose(err, angles, atol=1e-9)


def test_joint_angle_error_small_angles_and_quaternion_sign() -> None:
    axis = _unit(RNG.normal(size=(16, 3)))
    for angle in (1e-7, 1e-4, 0.3):
        np.testing.assert_allclose(metrics.joint_angle_error(axis * angle, np.zeros((16, 3))), angle, rtol=1e-6)
    q = axis_angle_to_quat(RNG.normal(size=(16, 3)))
    np.testing.assert_allclose(metrics.joint_angle_error(-q, q, quaternions=True), 0.0, atol=1e-7)
    # A 2π-equivalent axis-angle is the same rotation.
    np.testing.assert_allclose(metrics.joint_angle_error(axis * 2 * np.pi, np.zeros((16, 3))), 0.0, atol=1e-7)


def test_joint_angle_error_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError, match="ending in 3"):
        metrics.joint_angle_error(np.zeros((16, 4)), np.zeros((16, 4)))
    with pytest.raises(ValueError, match="do not broadcast"):
        metrics.joint_angle_error(np.zeros((16, 3)), np.zeros((15, 3)))


def test_mesh_error_of_translated_mesh_is_the_translation() -> None:
    vertices = RNG.normal(size=(2, 60, 3))
    shift = np.array([0.003, -0.004, 0.0])
    err = metrics.mesh_error(vertices + shift, vertices)
    assert err.shape == (2, 60)
    np.testing.assert_allclose(err, 0.005, atol=1e-12)


def test_keypoint_and_fingertip_errors() -> None:
    kp = RNG.normal(scale=0.05, size=(3, 21, 3))
    moved = kp + np.array([0.01, 0.0, 0.0])
    np.testing.assert_allclose(metrics.keypoint_error(moved, kp), 0.01, atol=1e-12)
    np.testing.assert_allclose(metrics.keypoint_error(moved, kp, wrist_relative=True), 0.0, atol=1e-12)
    bent = kp.copy()
    bent[:, KP_INDEX_TIP] += np.array([0.0, 0.0, 0.002])
    tips = metrics.fingertip_error(bent, kp)
    assert tips.shape == (3, 5)
    expected = np.where(np.array(KP_TIPS) == KP_INDEX_TIP, 0.002, 0.0)
    np.testing.assert_allclose(tips, np.broadcast_to(expected, (3, 5)), atol=1e-12)


def test_pinch_distance_between_parallel_pads() -> None:
    grid = np.stack(np.meshgrid(np.linspace(0, 0.01, 4), np.linspace(0, 0.01, 4)), axis=-1).reshape(-1, 2)
    pad_a = np.column_stack([grid, np.zeros(16)])
    # Laterally offset by 1 mm in x and y: the closest pair is (1, 1, 6) mm apart.
    pad_b = np.column_stack([grid + 0.001, np.full(16, 0.006)])
    vertices = np.concatenate([pad_a, pad_b, RNG.normal(size=(5, 3)) + 5.0])
    group_a, group_b = np.arange(16), np.arange(16, 32)
    gap = np.sqrt(0.001**2 + 0.001**2 + 0.006**2)
    assert metrics.pinch_distance(vertices, group_a, group_b) == pytest.approx(gap, abs=1e-12)
    batch = np.stack([vertices, vertices * 2.0])
    np.testing.assert_allclose(metrics.pinch_distance(batch, group_a, group_b), [gap, 2 * gap], atol=1e-12)
    with pytest.raises(ValueError, match="empty vertex group"):
        metrics.pinch_distance(vertices, [], group_b)


def test_chamfer_from_partial_cloud_to_vertices() -> None:
    axis = np.arange(6) * 0.02
    vertices = np.stack(np.meshgrid(axis, axis, axis), axis=-1).reshape(-1, 3)
    picked = RNG.choice(len(vertices), size=40, replace=False)
    offsets = _unit(RNG.normal(size=(40, 3))) * RNG.uniform(0.0, 0.005, size=(40, 1))
    points = vertices[picked] + offsets
    norms = np.linalg.norm(offsets, axis=1)
    assert metrics.chamfer_point_to_vertices(points, vertices) == pytest.approx(norms.mean(), abs=1e-12)
    assert metrics.chamfer_point_to_vertices(points, vertices, squared=True) == pytest.approx(
        (norms**2).mean(), abs=1e-15
    )
    # Unidirectional: mesh parts the partial cloud does not see cost nothing.
    far = np.concatenate([vertices, RNG.normal(size=(30, 3)) + 10.0])
    assert metrics.chamfer_point_to_vertices(vertices[picked], far) == pytest.approx(0.0, abs=1e-12)


def test_nearest_distances_match_kdtree_across_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    from scipy.spatial import cKDTree

    monkeypatch.setattr(metrics, "_CHUNK_ELEMENTS", 1000)
    points = RNG.normal(size=(700, 3))
    targets = RNG.normal(size=(90, 3))
    expected, _ = cKDTree(targets).query(points)
    np.testing.assert_allclose(metrics.nearest_distances(points, targets), expected, atol=1e-12)


def test_point_to_mesh_distance_on_a_cube() -> None:
    import trimesh

    cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    on_faces = np.array([[0.05, 0.01, -0.02], [-0.03, -0.05, 0.04], [0.0, 0.0, 0.05]])
    np.testing.assert_allclose(metrics.point_to_mesh_distance(on_faces, cube.vertices, cube.faces), 0.0, atol=1e-12)
    offsets = np.array([0.001, 0.02, 0.3])
    outside = np.array([[0.05 + offsets[0], 0.0, 0.0], [0.0, -0.05 - offsets[1], 0.01], [0.0, 0.0, 0.05 + offsets[2]]])
    np.testing.assert_allclose(metrics.point_to_mesh_distance(outside, cube.vertices, cube.faces), offsets, atol=1e-12)
    corner = np.array([[0.06, 0.07, 0.05]])
    np.testing.assert_allclose(
        metrics.point_to_mesh_distance(corner, cube.vertices, cube.faces), np.hypot(0.01, 0.02), atol=1e-12
    )
    with pytest.raises(ValueError, match="faces index vertices"):
        metrics.point_to_mesh_distance(corner, cube.vertices[:4], cube.faces)


def test_metrics_import_stays_light() -> None:
    code = "import sys, fsglove_sdk.metrics; print(sorted(m for m in ('torch', 'scipy', 'trimesh') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
