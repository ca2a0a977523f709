"""Hand-frame recordings as ``.npz`` arrays (the offline retarget input).

Keys: ``hand`` ("right"/"left"), ``betas`` ``(S,)``, ``times_ns`` ``(T,)`` int64,
``pose`` ``(T, 16, 3)``, ``keypoints`` ``(T, 21, 3)`` m, ``world_q_wrist`` ``(T, 4)`` w,x,y,z,
``world_p_wrist`` ``(T, 3)`` m.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand_stream import HandFrame

_SHAPES = {"pose": (16, 3), "keypoints": (21, 3), "world_q_wrist": (4,), "world_p_wrist": (3,)}


def save_hand_frames(path: str | Path, frames: Sequence[HandFrame]) -> Path:
    """Write ``frames`` (one hand, one shape) to ``path`` (.npz)."""
    p = Path(path)
    np.savez(p, hand=frames[0].hand.value, betas=frames[0].betas, times_ns=np.array([f.frame_time_ns for f in frames], dtype=np.int64),
             **{k: np.array([getattr(f, k) for f in frames]) for k in _SHAPES})  # fmt: skip
    return p


def load_hand_frames(path: str | Path) -> list[HandFrame]:
    """Read a hand-frame ``.npz``; ``ValueError`` names the file and the bad key."""
    p = Path(path)
    try:
        data = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: not a readable .npz hand recording: {exc}") from None
    with data:
        missing = [k for k in ("hand", "betas", "times_ns", *_SHAPES) if k not in data.files]
        if missing:
            raise ValueError(f"{p}: hand recording lacks keys {missing}")
        n = len(data["times_ns"])
        arrays = {k: data[k] for k in _SHAPES}
        for k, shape in _SHAPES.items():
            if arrays[k].shape != (n, *shape):
                raise ValueError(f"{p}: {k} must have shape {(n, *shape)}, got {arrays[k].shape}")
        hand = HandSide(str(data["hand"]))
        betas = data["betas"].astype(float)
        times = data["times_ns"].astype(np.int64)
    return [
        HandFrame(hand=hand, glove_id="recording", seq=i, frame_time_ns=int(times[i]), device_time_ns=int(times[i]), clock_offset_ns=0,
                  pose=arrays["pose"][i], betas=betas, world_q_wrist=arrays["world_q_wrist"][i], world_p_wrist=arrays["world_p_wrist"][i],
                  keypoints=arrays["keypoints"][i], joint_valid=np.ones(16, dtype=bool))
        for i in range(n)
    ]  # fmt: skip
