"""HandLayer (torch) and FastHand (numpy): MANO semantics, equivariance, gradients, mirroring."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fsglove_sdk.hand.fast import FastHand  # noqa: E402
from fsglove_sdk.hand.layer import HandLayer, axis_angle_to_matrix  # noqa: E402
from fsglove_sdk.hand.model_data import KEYPOINT_FROM_JOINT, KP_TIPS, KP_WRIST  # noqa: E402
from fsglove_sdk.hand.open_model_io import load_open_model, mirror_model  # noqa: E402
from fsglove_sdk.rotations import axis_angle_to_matrix as np_aa_to_matrix  # noqa: E402


@pytest.fixture(scope="module")
def right():
    return load_open_model("right")


@pytest.fixture(scope="module")
def with_posedirs(right):
    """The open model with random pose correctives, standing in for a real MANO file."""
    rng = np.random.default_rng(7)
    return dataclasses.replace(right, posedirs=rng.normal(0.0, 2e-3, (right.num_vertices, 3, 135)))


def reference_forward(data, pose_aa: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight per-joint, per-vertex transcription of MANO LBS (one frame), float64."""
    v = data.v_template + data.shapedirs @ betas
    J = data.J_regressor @ v
    R = np_aa_to_matrix(pose_aa)
    if data.posedirs is not None:
        feat = np.concatenate([(R[j] - np.eye(3)).ravel() for j in range(1, 16)])
        v = v + data.posedirs @ feat
    G = [None] * 16
    for j in range(16):
        local = np.eye(4)
        local[:3, :3] = R[j]
        p = data.parents[j]
        local[:3, 3] = J[j] if p < 0 else J[j] - J[p]
        G[j] = local if p < 0 else G[p] @ local
    joints = np.array([g[:3, 3] for g in G])
    skin = []
    for j in range(16):
        rest = np.eye(4)
        rest[:3, 3] = -J[j]
        skin.append(G[j] @ rest)
    vh = np.concatenate([v, np.ones((len(v), 1))], axis=1)
    out = np.zeros_like(v)
    for j in range(16):
        out += data.weights[:, j : j + 1] * (vh @ skin[j].T)[:, :3]
    return out, joints


def random_pose(rng, b: int, scale: float = 0.5) -> np.ndarray:
    return rng.normal(0.0, scale, (b, 16, 3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_zero_pose_returns_template(right, dtype):
    layer = HandLayer(right, dtype=dtype)
    out = layer(torch.zeros(3, 16, 3, dtype=dtype))
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert out.vertices.dtype == dtype and out.vertices.shape == (3, right.num_vertices, 3)
    np.testing.assert_allclose(out.vertices.numpy(), np.broadcast_to(right.v_template, (3, right.num_vertices, 3)), atol=tol)
    np.testing.assert_allclose(out.joints[0].numpy(), right.J_regressor @ right.v_template, atol=tol)


def test_joints_regressed_from_shaped_template(right):
    layer = HandLayer(right, dtype=torch.float64)
    betas = np.random.default_rng(1).normal(size=(2, 10))
    out = layer(torch.zeros(2, 16, 3, dtype=torch.float64), torch.tensor(betas))
    for b in range(2):
        v_shaped = right.v_template + right.shapedirs @ betas[b]
        np.testing.assert_allclose(out.vertices[b].numpy(), v_shaped, atol=1e-12)
        np.testing.assert_allclose(out.joints[b].numpy(), right.J_regressor @ v_shaped, atol=1e-12)
        kp = out.keypoints[b].numpy()
        joint_slots = KEYPOINT_FROM_JOINT >= 0
        np.testing.assert_allclose(kp[joint_slots], (right.J_regressor @ v_shaped)[KEYPOINT_FROM_JOINT[joint_slots]], atol=1e-12)
        np.testing.assert_allclose(kp[list(KP_TIPS)], v_shaped[right.tip_vertices()], atol=1e-12)


@pytest.mark.parametrize("model", ["right", "with_posedirs"])
def test_matches_reference_transcription(model, request):
    data = request.getfixturevalue(model)
    rng = np.random.default_rng(2)
    pose, betas = random_pose(rng, 2), rng.normal(size=(2, 10))
    out = HandLayer(data, dtype=torch.float64)(torch.tensor(pose), torch.tensor(betas))
    for b in range(2):
        verts, joints = reference_forward(data, pose[b], betas[b])
        np.testing.assert_allclose(out.vertices[b].numpy(), verts, atol=1e-12)
        np.testing.assert_allclose(out.joints[b].numpy(), joints, atol=1e-12)


def test_rigid_transform_equivariance(right):
    rng = np.random.default_rng(3)
    layer = HandLayer(right, dtype=torch.float64)
    pose = torch.tensor(random_pose(rng, 4))
    betas = torch.tensor(rng.normal(size=(4, 10)))
    base = layer(pose, betas)
    g = torch.tensor(rng.normal(0.0, 1.0, (4, 3)))
    t = torch.tensor(rng.normal(0.0, 0.5, (4, 3)))
    Rg = axis_angle_to_matrix(g)
    moved_pose = torch.cat([Rg[:, None] @ axis_angle_to_matrix(pose[:, :1]), axis_angle_to_matrix(pose[:, 1:])], 1)
    moved = layer(moved_pose, betas, transl=t)
    wrist = base.joints[:, :1]
    for name in ("vertices", "joints", "keypoints"):
        expect = (getattr(base, name) - wrist) @ Rg.transpose(1, 2) + wrist + t[:, None]
        torch.testing.assert_close(getattr(moved, name), expect, atol=1e-12, rtol=0)
    # 15 finger joints plus global_orient is the same hand as the 16-joint pose.
    split = layer(pose[:, 1:], betas, global_orient=pose[:, 0], transl=t)
    whole = layer(pose, betas, transl=t)
    torch.testing.assert_close(split.vertices, whole.vertices, atol=1e-12, rtol=0)


def test_rotation_matrix_input_equals_axis_angle(right):
    rng = np.random.default_rng(4)
    layer = HandLayer(right, dtype=torch.float64)
    pose = torch.tensor(random_pose(rng, 2, 1.0))
    a = layer(pose)
    b = layer(axis_angle_to_matrix(pose))
    torch.testing.assert_close(a.vertices, b.vertices, atol=1e-12, rtol=0)
    np.testing.assert_allclose(axis_angle_to_matrix(pose).numpy(), np_aa_to_matrix(pose.numpy()), atol=1e-12)


def test_gradients_match_finite_differences(with_posedirs):
    layer = HandLayer(with_posedirs, dtype=torch.float64)
    rng = np.random.default_rng(5)
    pose = torch.tensor(random_pose(rng, 1, 0.4), requires_grad=True)
    betas = torch.tensor(rng.normal(size=(1, 10)), requires_grad=True)
    sel = torch.tensor(rng.choice(with_posedirs.num_vertices, 40, replace=False))

    def f(p, b):
        out = layer(p, b)
        return torch.cat([out.vertices[:, sel].reshape(-1), out.keypoints.reshape(-1)])

    assert torch.autograd.gradcheck(f, (pose, betas), eps=1e-6, atol=1e-6)
    # Also finite at the exact rest pose (the axis-angle map's singular point).
    zero = torch.zeros(1, 16, 3, dtype=torch.float64, requires_grad=True)
    layer(zero, betas).vertices.sum().backward()
    assert torch.isfinite(zero.grad).all() and zero.grad.abs().sum() > 0


def test_float32_agrees_with_float64(right):
    rng = np.random.default_rng(6)
    pose, betas = random_pose(rng, 3), rng.normal(size=(3, 10))
    a = HandLayer(right, dtype=torch.float32)(torch.tensor(pose, dtype=torch.float32), torch.tensor(betas, dtype=torch.float32))
    b = HandLayer(right, dtype=torch.float64)(torch.tensor(pose), torch.tensor(betas))
    np.testing.assert_allclose(a.vertices.numpy(), b.vertices.numpy(), atol=2e-6)


@pytest.mark.parametrize("model", ["right", "with_posedirs"])
def test_fast_path_equals_layer(model, request):
    data = request.getfixturevalue(model)
    rng = np.random.default_rng(8)
    pose, betas, transl = random_pose(rng, 5), rng.normal(size=10), rng.normal(0, 1.0, (5, 3))
    out = HandLayer(data, dtype=torch.float64)(torch.tensor(pose), torch.tensor(betas), transl=torch.tensor(transl))
    fast = FastHand(data, betas)
    v, j, kp = fast.forward(pose, transl)
    np.testing.assert_allclose(v, out.vertices.numpy(), atol=1e-6)
    np.testing.assert_allclose(j, out.joints.numpy(), atol=1e-12)
    np.testing.assert_allclose(kp, out.keypoints.numpy(), atol=1e-6)
    v1, j1, kp1 = fast.forward(pose[2], transl[2])
    np.testing.assert_allclose(v1, out.vertices[2].numpy(), atol=1e-6)
    none, j2, kp2 = fast.forward(pose, transl, with_vertices=False)
    assert none is None
    np.testing.assert_allclose(kp2, kp, atol=1e-12)
    fast.set_betas(None)
    _, _, kp0 = fast.forward(np.zeros((16, 3)))
    np.testing.assert_allclose(kp0[KP_WRIST], data.J_regressor[0] @ data.v_template, atol=1e-12)


def test_left_hand_mirrors_right_pose(with_posedirs):
    """Left model with the mirrored pose = x-mirror of the right hand (posedirs included)."""
    left = mirror_model(with_posedirs)
    rng = np.random.default_rng(9)
    pose, betas = random_pose(rng, 2), rng.normal(size=(2, 10))
    mirrored = pose * np.array([1.0, -1.0, -1.0])
    r = HandLayer(with_posedirs, dtype=torch.float64)(torch.tensor(pose), torch.tensor(betas))
    lo = HandLayer(left, dtype=torch.float64)(torch.tensor(mirrored), torch.tensor(betas))
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(lo.vertices, r.vertices * flip, atol=1e-12, rtol=0)
    torch.testing.assert_close(lo.keypoints, r.keypoints * flip, atol=1e-12, rtol=0)
    shipped_left = load_open_model("left")
    out = HandLayer(shipped_left, dtype=torch.float64)(torch.tensor(mirrored))
    ref = HandLayer(load_open_model("right"), dtype=torch.float64)(torch.tensor(pose))
    torch.testing.assert_close(out.vertices, ref.vertices * flip, atol=1e-12, rtol=0)


def test_bad_input_is_named(right):
    layer = HandLayer(right)
    with pytest.raises(ValueError, match="pose"):
        layer(torch.zeros(2, 7, 3))
    with pytest.raises(ValueError, match="betas"):
        layer(torch.zeros(1, 16, 3), torch.zeros(1, 11))
    with pytest.raises(ValueError, match="global_orient"):
        layer(torch.zeros(1, 16, 3), global_orient=torch.zeros(1, 3))
    with pytest.raises(ValueError, match="pose_aa"):
        FastHand(right).forward(np.zeros((15, 3)))
    with pytest.raises(ValueError, match="betas"):
        FastHand(right, np.zeros(12))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
def test_cuda_matches_cpu(right):
    rng = np.random.default_rng(10)
    pose, betas = torch.tensor(random_pose(rng, 4)), torch.tensor(rng.normal(size=(4, 10)))
    cpu = HandLayer(right, dtype=torch.float64)(pose, betas)
    gpu = HandLayer(right, dtype=torch.float64, device="cuda")(pose.cuda(), betas.cuda())
    torch.testing.assert_close(gpu.vertices.cpu(), cpu.vertices, atol=1e-10, rtol=0)
