"""Batched forward kinematics with pytorch-kinematics, to verify retargeted trajectories.

A second, independent kinematics library reads the same URDF; joints are
matched by name (pytorch-kinematics orders them by tree, not by document).
"""

from __future__ import annotations

import numpy as np

from fsglove_retarget.robot import RobotHand


def fk_tips(hand: RobotHand, positions: np.ndarray) -> dict[str, np.ndarray]:
    """Fingertip positions ``(T, 3)`` in the URDF root frame, m, for ``(T, J)`` positions in ``hand.joint_names`` order."""
    import pytorch_kinematics as pk
    import torch

    chain = pk.build_chain_from_urdf(hand.config.urdf.read_bytes()).to(dtype=torch.float64)
    pk_names = chain.get_joint_parameter_names()
    index = {n: i for i, n in enumerate(hand.joint_names)}
    q = np.atleast_2d(np.asarray(positions, dtype=float))
    full = np.zeros((q.shape[0], len(pk_names)))
    for k, name in enumerate(pk_names):
        if name in index:
            full[:, k] = q[:, index[name]]
        elif name in hand.mimic:
            leader, mult, off = hand.mimic[name]
            full[:, k] = mult * q[:, index[leader]] + off
    frames = chain.forward_kinematics(torch.as_tensor(full))
    out = {}
    for f in hand.config.fingers:
        T = frames[f.tip_link].get_matrix().numpy()
        out[f.name] = T[:, :3, 3] + np.einsum("bij,j->bi", T[:, :3, :3], np.asarray(f.tip_offset))
    return out


def tip_errors(hand: RobotHand, positions: np.ndarray, palm_targets: dict[str, np.ndarray], world_R_palm: np.ndarray,
               world_p_palm: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    """Per-finger ``(T,)`` distance between FK tips and ``(T, 3)`` palm-frame targets, m."""
    tips = fk_tips(hand, positions)
    return {f: np.linalg.norm(tips[f] - (palm_targets[f] @ world_R_palm.T + world_p_palm), axis=1) for f in palm_targets}
