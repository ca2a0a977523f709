"""Differentiable MANO-format linear-blend-skinning layer (torch).

Follows the smplx/manopth semantics, so an official MANO file gives the
reference results: ``v_shaped = v_template + shapedirs·β``; joints
``J = J_regressor·v_shaped``; pose correctives from ``(R_j − I)`` of joints
1..15 when the model has ``posedirs``; forward kinematics along the MANO tree,
each joint rotating about its rest position; LBS with ``weights``. Flat-hand
mean: zero pose returns the template. Outputs are in the model frame rotated by
``global_orient`` about the wrist joint and shifted by ``transl``, m.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from fsglove_sdk.hand.model_data import KEYPOINT_FROM_JOINT, NUM_JOINTS, HandModelData


class HandOutput(NamedTuple):
    """Posed hand, m.

    Attributes:
        vertices: ``(B, V, 3)``.
        joints: ``(B, 16, 3)`` MANO joint order.
        keypoints: ``(B, 21, 3)`` OpenPose order (``KP_*`` constants).
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    keypoints: torch.Tensor


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` from axis-angle ``(..., 3)``; smooth at zero."""
    theta2 = (aa * aa).sum(-1, keepdim=True)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(theta2_safe)
    # Taylor series near zero keeps gradients finite at the rest pose.
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*aa.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(K)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


class HandLayer(torch.nn.Module):
    """LBS hand model from a ``HandModelData`` (right or left)."""

    def __init__(self, data: HandModelData, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
        super().__init__()
        self.hand = data.hand
        self.num_betas = data.num_betas
        self.num_vertices = data.num_vertices

        def buf(name: str, array: np.ndarray, dt: torch.dtype = dtype) -> None:
            self.register_buffer(name, torch.as_tensor(np.ascontiguousarray(array), dtype=dt, device=device))

        buf("v_template", data.v_template)
        buf("shapedirs", data.shapedirs.reshape(-1, data.num_betas))
        buf("J_regressor", data.J_regressor)
        buf("weights", data.weights)
        buf("faces", data.faces, torch.long)
        self.has_posedirs = data.posedirs is not None
        if self.has_posedirs:
            buf("posedirs", data.posedirs.reshape(-1, data.posedirs.shape[2]).T)
        self.parents = [int(p) for p in data.parents]
        kp_joint = [int(j) for j in KEYPOINT_FROM_JOINT]
        tips = data.tip_vertices()
        self._kp_joint_slots = [k for k, j in enumerate(kp_joint) if j >= 0]
        self._kp_joint_index = [j for j in kp_joint if j >= 0]
        self._kp_tip_slots = [k for k, j in enumerate(kp_joint) if j < 0]
        buf("tip_vertices", tips, torch.long)
        order = torch.empty(len(kp_joint), dtype=torch.long)
        order[self._kp_joint_slots] = torch.arange(len(self._kp_joint_slots))
        order[self._kp_tip_slots] = torch.arange(len(self._kp_tip_slots)) + len(self._kp_joint_slots)
        self.register_buffer("_kp_order", order.to(device))

    def _rotations(self, pose: torch.Tensor, global_orient: torch.Tensor | None) -> torch.Tensor:
        """``(B, 16, 3, 3)`` joint rotations from any accepted pose layout."""
        if pose.dim() == 4 and pose.shape[-2:] == (3, 3):
            rot = pose
        elif pose.dim() == 3 and pose.shape[-1] == 3:
            rot = axis_angle_to_matrix(pose)
        elif pose.dim() == 2 and pose.shape[-1] in (45, 48):
            rot = axis_angle_to_matrix(pose.reshape(pose.shape[0], -1, 3))
        else:
            raise ValueError(f"pose: expected (B,16,3)/(B,15,3) axis-angle or (B,16,3,3)/(B,15,3,3) matrices, got {tuple(pose.shape)}")
        n = rot.shape[1]
        if n == NUM_JOINTS:
            if global_orient is not None:
                raise ValueError("global_orient: give it only with a 15-joint pose (the 16-joint pose holds the wrist)")
            return rot
        if n != NUM_JOINTS - 1:
            raise ValueError(f"pose: expected 16 or 15 joints, got {n}")
        B = rot.shape[0]
        if global_orient is None:
            root = torch.eye(3, dtype=rot.dtype, device=rot.device).expand(B, 1, 3, 3)
        elif global_orient.shape[-2:] == (3, 3):
            root = global_orient.reshape(B, 1, 3, 3)
        else:
            root = axis_angle_to_matrix(global_orient.reshape(B, 1, 3))
        return torch.cat([root, rot], dim=1)

    def forward(
        self,
        pose: torch.Tensor,
        betas: torch.Tensor | None = None,
        global_orient: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
    ) -> HandOutput:
        """Posed vertices, joints and keypoints.

        Args:
            pose: ``(B, 16, 3)`` axis-angle (index 0 = wrist), or ``(B, 15, 3)``
                finger joints with ``global_orient``; or matrices ``(B, 16|15, 3, 3)``.
            betas: ``(B, S)`` or ``(S,)`` shape coefficients (``S`` ≤ the model's); zeros if omitted.
            global_orient: ``(B, 3)`` axis-angle or ``(B, 3, 3)`` wrist rotation (15-joint pose only).
            transl: ``(B, 3)`` translation, m.
        """
        R = self._rotations(pose, global_orient)
        B = R.shape[0]
        dtype = self.v_template.dtype
        R = R.to(dtype)
        # v_shaped stays (V, 3) when the whole batch shares one shape: skinning is then one GEMM.
        v_shaped = self.v_template
        if betas is not None:
            betas = betas.to(dtype)
            s = betas.shape[-1]
            if s > self.num_betas:
                raise ValueError(f"betas: model has {self.num_betas} shape coefficients, got {s}")
            dirs = self.shapedirs[:, :s]
            if betas.dim() == 1:
                v_shaped = v_shaped + (dirs @ betas).view(-1, 3)
            else:
                v_shaped = v_shaped + (betas @ dirs.T).view(betas.shape[0], -1, 3)
        J = torch.matmul(self.J_regressor, v_shaped).expand(B, -1, -1)
        v_posed = v_shaped
        if self.has_posedirs:
            eye = torch.eye(3, dtype=dtype, device=R.device)
            feat = (R[:, 1:] - eye).reshape(B, -1)
            v_posed = v_posed + (feat @ self.posedirs).view(B, -1, 3)
        # Forward kinematics: world_T_joint with each joint rotating about its rest position.
        rel = J.clone()
        rel[:, 1:] = J[:, 1:] - J[:, self.parents[1:]]
        glob_R = [R[:, 0]]
        glob_t = [J[:, 0]]
        for j in range(1, NUM_JOINTS):
            p = self.parents[j]
            glob_R.append(glob_R[p] @ R[:, j])
            glob_t.append(glob_t[p] + (glob_R[p] @ rel[:, j, :, None])[..., 0])
        world_R = torch.stack(glob_R, dim=1)
        joints = torch.stack(glob_t, dim=1)
        # Stacked skinning affines S[b, j, l, :] with v_h @ S[b, j] = world_R (v − J_rest) + joint.
        t = joints - (world_R @ J[..., None])[..., 0]
        S = torch.cat([world_R.transpose(-1, -2), t[:, :, None, :]], dim=2)
        verts = _skin(self.weights, S, v_posed)
        if transl is not None:
            transl = transl.to(dtype).view(B, 1, 3)
            verts = verts + transl
            joints = joints + transl
        kp = torch.cat([joints[:, self._kp_joint_index], verts[:, self.tip_vertices]], dim=1)
        return HandOutput(verts, joints, kp[:, self._kp_order])


def _skin(weights: torch.Tensor, S: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """LBS: rest points ``v`` ``(V, 3)`` or ``(B, V, 3)``, affines ``S`` ``(B, 16, 4, 3)`` → ``(B, V, 3)``."""
    B, J = S.shape[:2]
    if v.dim() == 2:
        # Shared rest shape: fold the vertices into the weights, one (V, 64) x (64, 3B) product.
        vh = torch.cat([v, torch.ones_like(v[:, :1])], dim=1)
        blend = (weights[:, :, None] * vh[:, None, :]).reshape(v.shape[0], 4 * J)
        out = blend @ S.reshape(B, 4 * J, 3).permute(1, 0, 2).reshape(4 * J, 3 * B)
        return out.view(-1, B, 3).permute(1, 0, 2)
    # Per-vertex blended affines from one (V, 16) x (16, 12B) product, then applied per frame.
    T = (weights @ S.permute(1, 0, 2, 3).reshape(J, B * 12)).view(-1, B, 4, 3).permute(1, 0, 2, 3)
    out = T[:, :, 3]
    for k in range(3):
        out = out + v[..., k : k + 1] * T[:, :, k]
    return out
