"""Offline retarget inputs: hand-frame ``.npz`` arrays, and ``fsglove record`` MCAP files via the replay source.

``.npz`` keys: ``hand`` ("right"/"left"), ``betas`` ``(S,)``, ``times_ns`` ``(T,)`` int64,
``pose`` ``(T, 16, 3)``, ``keypoints`` ``(T, 21, 3)`` m, ``world_q_wrist`` ``(T, 4)`` w,x,y,z,
``world_p_wrist`` ``(T, 3)`` m.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.model_data import HandModelData
from fsglove_sdk.hand_stream import HandFrame, HandTracker
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.sources import open_source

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


@dataclass
class RecordedGlove:
    """An MCAP recording opened as a glove source (the ``replay`` source), ready to calibrate.

    Attributes:
        source: The replay source (close it when done; it is a context manager).
        hand: The hand it plays.
        profile: Calibration profile: the one given, else the one stored in the recording.
        total_frames: Glove frames in the file (all hands) when its summary says, else ``None``.
    """

    source: Source
    hand: HandSide
    profile: CalibrationProfile
    total_frames: int | None

    def hand_frames(self, model: HandModelData | None = None) -> Iterator[HandFrame]:
        """Calibrated hand frames of the recording, as fast as they compute."""
        tracker = HandTracker(self.profile, model or load_hand_model(self.hand))
        return tracker.stream(self.source.frames())


def _source_profiles(source: Source) -> dict[HandSide, CalibrationProfile]:
    # Through the source only (never the recorder plugin's package): a replay source offers the
    # profiles stored with the recording; other sources have none.
    profiles = getattr(source, "profiles", None)
    return dict(profiles()) if callable(profiles) else {}


def _source_frame_count(source: Source) -> int | None:
    count = getattr(source, "glove_frame_count", None)
    return count() if callable(count) else None


def open_recorded_glove(path: str | Path, hand: HandSide | str | None = None, profile: CalibrationProfile | None = None) -> RecordedGlove:
    """Open an ``fsglove record`` MCAP file through the ``replay`` source (``speed=max``).

    ``hand`` picks a hand (default: the first one recorded); ``profile`` overrides the stored one.
    ``ValueError`` (or ``PluginError`` when no replay source is installed) names what was wrong.
    """
    spec = f"replay:{path},speed=max" + (f",hand={HandSide.parse(hand).value}" if hand is not None else "")
    source = open_source(spec)
    try:
        side = HandSide.parse(getattr(source, "hand", None) or (profile.hand if profile else "right"))
        if profile is None:
            stored = _source_profiles(source)
            if side not in stored:
                found = ", ".join(sorted(h.value for h in stored)) or "none"
                raise ValueError(f"{path}: no calibration profile for the {side.value} hand in the recording (found: {found}); pass --profile")
            profile = stored[side]
        elif profile.hand is not side:
            raise ValueError(f"{path}: the profile is for the {profile.hand.value} hand but the recording plays the {side.value} hand; pass --hand")
        total = _source_frame_count(source)
    except BaseException:
        source.close()
        raise
    return RecordedGlove(source, side, profile, total)
