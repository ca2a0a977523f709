"""Posed positions of a few model vertices (contact patches, landmarks), cheaply, in torch.

The same linear-blend skinning as ``HandLayer`` (exact for the kept vertices),
restricted to what a contact optimiser needs: the kept vertices' template and
shape basis (linear in β), the regressed joints' template and shape basis, and
forward kinematics done one tree level at a time (the MANO tree is three joints
deep below the wrist) instead of joint by joint. Pure tensor code without
in-place writes, so ``torch.func`` transforms (``jacfwd``, ``vmap``) apply.
"""

from __future__ import annotations

import numpy as np
import torch

from fsglove_sdk.hand.model_data import NUM_JOINTS, HandModelData


def _tree_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joints grouped by depth below the root (root excluded), each level in increasing order."""
    depth = np.zeros(len(parents), dtype=int)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]


class PatchKinematics:
    """Model-frame positions of ``vertex_ids`` for joint rotations and a shape.

    Attributes:
        vertex_ids: ``(K,)`` original model indices, in output order.
    """

    def __init__(self, model: HandModelData, vertex_ids: np.ndarray, dtype: torch.dtype = torch.float64):
        ids = np.asarray(vertex_ids, dtype=np.int64).ravel()
        if ids.size and (ids.min() < 0 or ids.max() >= model.num_vertices):
            raise ValueError(f"PatchKinematics: vertex ids must lie in 0..{model.num_vertices - 1}")
        self.vertex_ids = ids
        S = model.num_betas

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

        self._v_template = t(model.v_template[ids])  # (K, 3)
        self._v_dirs = t(model.shapedirs[ids].reshape(-1, S))  # (3K, S)
        self._j_template = t(model.J_regressor @ model.v_template)  # (16, 3)
        self._j_dirs = t(np.einsum("jv,vcs->jcs", model.J_regressor, model.shapedirs).reshape(-1, S))  # (48, S)
        self._weights = t(model.weights[ids])  # (K, 16)
        self._posedirs = None if model.posedirs is None else t(model.posedirs[ids].reshape(-1, model.posedirs.shape[2]).T)
        self._eye = torch.eye(3, dtype=dtype)
        parents = np.asarray(model.parents, dtype=np.int64)
        levels = _tree_levels(parents)
        order = np.concatenate([[0], *levels])
        slot_of = np.argsort(order)  # joint -> its slot in the concatenation of finished levels
        self._levels = [(torch.as_tensor(lv), torch.as_tensor(parents[lv]), torch.as_tensor(slot_of[parents[lv]])) for lv in levels]
        self._unorder = torch.as_tensor(slot_of)
        self._num_betas = S

    def shaped(self, betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest vertices ``(..., K, 3)`` and joints ``(..., 16, 3)`` for ``betas`` ``(..., S')``, S' ≤ S, m."""
        s = betas.shape[-1]
        lead = betas.shape[:-1]
        v = self._v_template + (betas @ self._v_dirs[:, :s].T).reshape(*lead, -1, 3)
        j = self._j_template + (betas @ self._j_dirs[:, :s].T).reshape(*lead, -1, 3)
        return v, j

    def vertices(self, R: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """Posed vertices ``(B, K, 3)``, m.

        Args:
            R: ``(B, 16, 3, 3)`` joint rotations ``parent_R_child`` (joint 0: the wrist's global orientation).
            betas: ``(S',)`` one shape for the batch, or ``(B, S')`` one per pose.
        """
        v, J = self.shaped(betas)
        B = R.shape[0]
        J = J.expand(B, -1, -1)
        if self._posedirs is not None:
            feat = (R[:, 1:] - self._eye).reshape(B, -1)
            v = v + (feat @ self._posedirs).reshape(B, -1, 3)
        done_R = R[:, :1]
        done_t = J[:, :1]
        for level, par, slot in self._levels:
            pR = done_R[:, slot]
            rel = J[:, level] - J[:, par]
            done_R = torch.cat([done_R, pR @ R[:, level]], dim=1)
            done_t = torch.cat([done_t, done_t[:, slot] + (pR @ rel[..., None])[..., 0]], dim=1)
        world_R = done_R[:, self._unorder]  # (B, 16, 3, 3)
        joints = done_t[:, self._unorder]  # (B, 16, 3)
        offset = joints - (world_R @ J[..., None])[..., 0]
        # Per-vertex blended affine, then applied: (K, 16) x (B, 16, 12).
        A = torch.cat([world_R.reshape(B, NUM_JOINTS, 9), offset], dim=-1)
        blend = torch.einsum("kj,bjc->bkc", self._weights, A)
        Rb = blend[..., :9].reshape(B, -1, 3, 3)
        return (Rb @ v.expand(B, -1, -1)[..., None])[..., 0] + blend[..., 9:]
