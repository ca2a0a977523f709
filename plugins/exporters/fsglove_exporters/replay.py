"""The ``replay`` source: a recording played back as a glove, at recorded timing or as fast as possible.

``--source replay:rec.mcap`` plays the first hand in the file in real time;
options after commas: ``hand=left``, ``speed=2`` (times real time), ``speed=max``
(no waiting), ``loop=1``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth
from fsglove_sdk.plugin_api import Source

from fsglove_exporters.mcap_reader import Recording, RecordingError


class ReplaySource(Source):
    """Glove frames of one hand from an fsglove MCAP recording.

    Args:
        path: The recording.
        hand: Which hand to play; the first glove frame's hand if ``None``.
        speed: Playback rate relative to the recording (``float('inf')``: as fast as possible).
        loop: Start over at the end until closed.
        strict: Refuse a truncated file instead of playing what it holds.
    """

    name = "replay"
    description = "play an fsglove MCAP recording back as a glove"

    def __init__(self, path: str, hand: HandSide | str | None = None, speed: float = 1.0, loop: bool = False,
                 strict: bool = False) -> None:  # fmt: skip
        if not speed > 0:
            raise ValueError(f"replay source: speed must be > 0, got {speed}")
        self.recording = Recording(path, strict=strict)
        self.hand = None if hand is None else HandSide.parse(hand)
        if self.hand is None:
            first = next(self.recording.glove_frames(), None)
            if first is None:
                raise RecordingError(f"{path}: holds no glove frames to replay")
            self.hand = first.hand
        self.speed = float(speed)
        self.loop = loop
        self._stop = threading.Event()
        self._health = [ImuHealth(imu=k, port=f"replay:{path}", connected=True) for k in range(NUM_IMUS)]

    @classmethod
    def from_spec(cls, spec: str) -> "ReplaySource":
        """``"rec.mcap"``, ``"rec.mcap,hand=left,speed=max,loop=1"``."""
        path, *parts = [p.strip() for p in spec.split(",")]
        if not path:
            raise ValueError("replay source: give the recording, e.g. --source replay:rec.mcap")
        kwargs: dict[str, object] = {}
        for part in parts:
            key, _, value = part.partition("=")
            if key == "hand":
                kwargs["hand"] = HandSide.parse(value)
            elif key == "speed":
                try:
                    kwargs["speed"] = float("inf") if value in ("max", "fast") else float(value)
                except ValueError:
                    raise ValueError(f"replay source: speed={value!r} is not a number or 'max'") from None
            elif key == "loop":
                kwargs["loop"] = value.lower() in ("1", "true", "yes")
            else:
                raise ValueError(f"replay source: unknown option {key!r} in {spec!r}; use hand, speed, loop")
        return cls(path, **kwargs)  # type: ignore[arg-type]

    def frames(self) -> Iterator[GloveFrame]:
        """The recorded frames, paced by their ``frame_time_ns`` divided by ``speed``."""
        while not self._stop.is_set():
            start_wall = time.monotonic_ns()
            first_ns = None
            for frame in self.recording.glove_frames(self.hand):
                if first_ns is None:
                    first_ns = frame.frame_time_ns
                if self.speed != float("inf"):
                    due = start_wall + (frame.frame_time_ns - first_ns) / self.speed
                    wait_s = (due - time.monotonic_ns()) / 1e9
                    if wait_s > 0 and self._stop.wait(wait_s):
                        return
                if self._stop.is_set():
                    return
                for k, s in enumerate(frame.samples):
                    if s is not None and frame.fresh[k]:
                        h = self._health[k]
                        h.frames += 1
                        h.last_seen_ns = s.host_time_ns
                yield frame
            if not self.loop or first_ns is None:
                return

    def profiles(self) -> dict[HandSide, CalibrationProfile]:
        """The calibration profiles stored in the recording, by hand."""
        return self.recording.profiles()

    def glove_frame_count(self) -> int | None:
        """Frames this source will play (one pass), ``None`` when the file has no summary."""
        return self.recording.glove_frame_count(self.hand)

    def health(self) -> list[ImuHealth]:
        """Samples replayed per IMU."""
        return list(self._health)

    def close(self) -> None:
        """Stop playback. Idempotent."""
        self._stop.set()
        for h in self._health:
            h.connected = False
