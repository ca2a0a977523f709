"""Hand frames straight from simulator ground truth (for tests, benchmarks and demos).

The keypoints come from the real hand model (``FastHand``) at the true pose,
shape and wrist position: what a perfectly calibrated glove would stream.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import HandModelData
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.rotations import axis_angle_to_quat


def hand_frame(model: HandModelData, hand: FastHand, betas: np.ndarray, pose: np.ndarray,
               world_p_wrist: np.ndarray | None = None, time_ns: int = 0, seq: int = 0) -> HandFrame:  # fmt: skip
    """One ``HandFrame`` of shape ``betas`` at ``(16, 3)`` ``pose``; ``hand`` is a ``FastHand`` set to ``betas``."""
    rest_wrist = hand.joints_rest[0]
    wrist = rest_wrist if world_p_wrist is None else np.asarray(world_p_wrist, dtype=float)
    _, _, kp = hand.forward(pose, transl=wrist - rest_wrist, with_vertices=False)
    return HandFrame(
        hand=model.hand, glove_id="sim", seq=seq, frame_time_ns=int(time_ns), device_time_ns=int(time_ns), clock_offset_ns=0,
        pose=np.asarray(pose, dtype=float), betas=np.asarray(betas, dtype=float), world_q_wrist=axis_angle_to_quat(pose[0]),
        world_p_wrist=wrist, keypoints=kp, joint_valid=np.ones(16, dtype=bool), tracked=world_p_wrist is not None,
    )  # fmt: skip


def hand_frames(model: HandModelData, betas: np.ndarray, poses: np.ndarray, wrist_positions: np.ndarray | None = None,
                times_ns: np.ndarray | None = None) -> list[HandFrame]:  # fmt: skip
    """``HandFrame``s for ``(T, 16, 3)`` poses (and ``(T, 3)`` wrist offsets from the rest wrist, m)."""
    hand = FastHand(model, betas)
    out = []
    for i, pose in enumerate(np.asarray(poses, dtype=float)):
        wrist = None if wrist_positions is None else hand.joints_rest[0] + wrist_positions[i]
        t = int(times_ns[i]) if times_ns is not None else i * 10_000_000
        out.append(hand_frame(model, hand, betas, pose, wrist, t, i))
    return out


def pinch_sweep(pinch: np.ndarray, open_pose: np.ndarray, close_frames: int = 60, hold_frames: int = 20) -> np.ndarray:
    """``(2 · close_frames + hold_frames, 16, 3)`` poses: ``open_pose`` → ``pinch`` (linear in axis-angle), held, and back.

    A slow sweep passes through every thumb–finger gap between the two poses.
    """
    s = np.linspace(0.0, 1.0, close_frames)[:, None, None]
    closing = open_pose + s * (pinch - open_pose)
    return np.concatenate([closing, np.repeat(pinch[None], hold_frames, 0), closing[::-1]])


def true_pulp_gaps(model: HandModelData, betas: np.ndarray, poses: np.ndarray, fingers: tuple[str, ...]) -> np.ndarray:
    """``(T, F)`` ground-truth thumb–finger pulp gaps, m: closest approach of the skinned pulp patches at ``(T, 16, 3)`` poses."""
    from fsglove_sdk.metrics import pinch_distance

    hand = FastHand(model, betas)
    groups = model.vertex_groups
    out = np.empty((len(poses), len(fingers)))
    for i, pose in enumerate(np.asarray(poses, dtype=float)):
        v, _, _ = hand.forward(pose)
        out[i] = [pinch_distance(v, groups["pulp_thumb"], groups[f"pulp_{f}"]) for f in fingers]
    return out
