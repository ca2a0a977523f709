"""Numpy forward pass for streaming: single frames or small batches, fixed shape.

Same semantics as ``HandLayer`` (MANO/smplx), without torch's per-call
overhead. The shaped template, rest joints and bone offsets are cached for the
current β; a frame then costs the rotations, three batched FK levels and one
skinning product.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.model_data import KEYPOINT_FROM_JOINT, NUM_JOINTS, HandModelData
from fsglove_sdk.rotations import axis_angle_to_matrix


def _fk_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Non-root joints grouped by depth, so each level's parents are already posed."""
    depth = np.zeros(len(parents), dtype=int)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]


class FastHand:
    """Cached numpy LBS for one hand shape.

    Outputs are in the model frame (wrist rotation about the rest wrist joint,
    then ``transl``), m, float64.
    """

    def __init__(self, data: HandModelData, betas: np.ndarray | None = None):
        self._data = data
        self._parents = np.asarray(data.parents)
        self._levels = _fk_levels(self._parents)
        self._weights = np.ascontiguousarray(data.weights, dtype=np.float64)
        self._tips = data.tip_vertices()
        self._tip_weights = self._weights[self._tips]
        self._posedirs = None
        if data.posedirs is not None:
            self._posedirs = np.ascontiguousarray(data.posedirs.reshape(-1, data.posedirs.shape[2]).T)
        kp = np.asarray(KEYPOINT_FROM_JOINT)
        self._kp_joint_slots = np.flatnonzero(kp >= 0)
        self._kp_joints = kp[kp >= 0]
        self._kp_tip_slots = np.flatnonzero(kp < 0)
        self.set_betas(betas)

    def set_betas(self, betas: np.ndarray | None) -> None:
        """Set the shape ``(S,)`` (zeros if ``None``) and refresh the cached rest state."""
        d = self._data
        v = d.v_template.astype(np.float64)
        if betas is not None:
            betas = np.asarray(betas, dtype=np.float64).reshape(-1)
            if betas.size > d.num_betas:
                raise ValueError(f"betas: model has {d.num_betas} shape coefficients, got {betas.size}")
            v = v + d.shapedirs[:, :, : betas.size] @ betas
        self.v_shaped = np.ascontiguousarray(v)
        self.joints_rest = d.J_regressor @ v
        rel = self.joints_rest.copy()
        rel[1:] -= self.joints_rest[self._parents[1:]]
        self._rel = rel
        # Rest vertices folded into the blend weights: row v holds w_vj * (x, y, z, 1).
        # float32 keeps the per-frame product memory-light; error stays below 1e-7 m.
        vh = np.concatenate([v, np.ones((len(v), 1))], axis=1)
        blend = (self._weights[:, :, None] * vh[:, None, :]).reshape(len(v), 4 * NUM_JOINTS)
        self._blend_v = np.ascontiguousarray(blend, dtype=np.float32)
        self._blend_tips = np.ascontiguousarray(self._blend_v[self._tips])

    def forward(
        self, pose_aa: np.ndarray, transl: np.ndarray | None = None, with_vertices: bool = True
    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """Pose the cached shape.

        Args:
            pose_aa: ``(16, 3)`` or ``(B, 16, 3)`` axis-angle, wrist first, radians.
            transl: ``(3,)`` or ``(B, 3)`` translation, m.
            with_vertices: Skip the full mesh (keypoints need only the tip vertices).

        Returns:
            ``(vertices (…, V, 3) | None, joints (…, 16, 3), keypoints (…, 21, 3))``,
            batch axis present iff ``pose_aa`` had one.
        """
        pose = np.asarray(pose_aa, dtype=np.float64)
        single = pose.ndim == 2
        if pose.shape[-2:] != (NUM_JOINTS, 3) or pose.ndim not in (2, 3):
            raise ValueError(f"pose_aa: expected (16, 3) or (B, 16, 3), got {pose.shape}")
        pose = pose.reshape(-1, NUM_JOINTS, 3)
        B = pose.shape[0]
        R = axis_angle_to_matrix(pose)
        world_R = np.empty_like(R)
        joints = np.empty((B, NUM_JOINTS, 3))
        world_R[:, 0] = R[:, 0]
        joints[:, 0] = self.joints_rest[0]
        for level in self._levels:
            p = self._parents[level]
            world_R[:, level] = world_R[:, p] @ R[:, level]
            joints[:, level] = joints[:, p] + np.einsum("bjkl,jl->bjk", world_R[:, p], self._rel[level])
        t = joints - np.einsum("bjkl,jl->bjk", world_R, self.joints_rest)
        # S[b, 4j + l, c]: v_h @ S = world_R v + t, summed over joints by the blend matrix.
        S = np.concatenate([world_R.transpose(0, 1, 3, 2), t[:, :, None, :]], axis=2).reshape(B, 4 * NUM_JOINTS, 3)
        verts = None
        if self._posedirs is None:
            S32 = S.astype(np.float32)
            if with_vertices:
                verts = _blend(self._blend_v, S32)
                tips = verts[:, self._tips]
            else:
                tips = _blend(self._blend_tips, S32)
        else:
            feat = (R[:, 1:] - np.eye(3)).reshape(B, -1)
            v_rest = self.v_shaped + (feat @ self._posedirs).reshape(B, -1, 3)
            if with_vertices:
                verts = _skin(self._weights, S, v_rest)
                tips = verts[:, self._tips]
            else:
                tips = _skin(self._tip_weights, S, v_rest[:, self._tips])
        if transl is not None:
            # Weights sum to 1, so the shift is added after blending, in float64.
            shift = np.asarray(transl, dtype=np.float64).reshape(-1, 1, 3)
            joints = joints + shift
            tips = tips + shift
            if verts is not None:
                verts += shift
        kp = np.empty((B, len(KEYPOINT_FROM_JOINT), 3))
        kp[:, self._kp_joint_slots] = joints[:, self._kp_joints]
        kp[:, self._kp_tip_slots] = tips
        if single:
            return (None if verts is None else verts[0]), joints[0], kp[0]
        return verts, joints, kp


def _blend(blend: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Posed points ``(B, N, 3)`` from blend rows ``(N, 64)`` and stacked affines ``S`` ``(B, 64, 3)``."""
    B = S.shape[0]
    if B == 1:
        return (blend @ S[0]).astype(np.float64)[None]
    out = blend @ S.transpose(1, 0, 2).reshape(S.shape[1], 3 * B)
    return out.reshape(-1, B, 3).transpose(1, 0, 2).astype(np.float64)


def _skin(weights: np.ndarray, S: np.ndarray, v: np.ndarray) -> np.ndarray:
    """LBS of per-frame rest points ``v`` ``(B, N, 3)`` with stacked affines ``S`` ``(B, 64, 3)``."""
    vh = np.concatenate([v, np.ones(v.shape[:2] + (1,))], axis=2)
    A = S.reshape(S.shape[0], NUM_JOINTS, 4, 3)
    # Per-vertex blended affine (B, N, 4, 3), then apply to homogeneous points.
    T = np.einsum("nj,bjlc->bnlc", weights, A)
    return np.einsum("bnl,bnlc->bnc", vh, T)
