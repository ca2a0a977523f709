"""Ground truth of a simulated glove run, one record per frame tick, keyed by host time."""

from __future__ import annotations

import bisect
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.sim.imu_model import SimulatedWearing

SENT, DROPPED, CORRUPTED, OVERFLOW = 0, 1, 2, 3
"""Per-IMU event codes of a frame: written intact, never written (injected loss), written
with one payload byte flipped (injected corruption), not written because the port's
buffer was full (nobody reading)."""

EVENT_NAMES = ("sent", "dropped", "corrupted", "overflow")

_FIELDS = ("frame_index", "host_time_ns", "device_time_ms", "angles", "pose", "model_R_link",
           "wrist_position", "heading_rad", "quat", "events")  # fmt: skip


@dataclass(frozen=True)
class GroundTruthFrame:
    """The truth behind one frame tick.

    Attributes:
        frame_index: Tick number from the start of the run.
        host_time_ns: Host ``time.monotonic_ns`` when the tick was written (simulated time offline).
        device_time_ms: ``(16,)`` device timestamps sent, ms.
        angles: ``(16, 3)`` anatomical angles, rad. pose: ``(16, 3)`` MANO axis-angle.
        model_R_link: ``(16, 3, 3)`` link rotations in the model world.
        wrist_position: ``(3,)`` m, model world.
        heading_rad: ``(16,)`` each IMU world's heading (offset + drift), rad.
        quat: ``(16, 4)`` the orientation each IMU sent (w,x,y,z), before any corruption.
        events: ``(16,)`` int8 event codes (``SENT`` ...), indexed by IMU.
    """

    frame_index: int
    host_time_ns: int
    device_time_ms: np.ndarray
    angles: np.ndarray
    pose: np.ndarray
    model_R_link: np.ndarray
    wrist_position: np.ndarray
    heading_rad: np.ndarray
    quat: np.ndarray
    events: np.ndarray


_TRIM_BATCH = 256
"""Expired records are dropped in batches of at least this many (amortises the list shift)."""


class GroundTruth:
    """Thread-safe store of ``GroundTruthFrame`` records plus the wearing.

    The writer thread appends; readers take ``arrays()`` snapshots or ``lookup`` by time.
    By default every record is kept (what scoring and ``save`` need). A long run whose
    truth nobody reads (``fsglove sim``) sets a retention window with ``retain`` so
    memory stays flat: records older than the newest by more than the window are dropped.
    """

    def __init__(self, wearing: SimulatedWearing, hand: HandSide | str, rate_hz: float, port_imus: np.ndarray,
                 retain_s: float | None = None) -> None:  # fmt: skip
        self.wearing = wearing
        self.hand = HandSide.parse(hand)
        self.rate_hz = float(rate_hz)
        self.port_imus = np.asarray(port_imus, dtype=np.int64)
        self._lock = threading.Lock()
        self._records: list[GroundTruthFrame] = []
        self._times: list[int] = []
        self._retain_ns: int | None = None
        self.appended = 0
        """Records appended so far (kept or dropped)."""
        self.dropped = 0
        """Records dropped by the retention window."""
        self.retain(retain_s)

    def retain(self, seconds: float | None) -> None:
        """Keep only the last ``seconds`` of host time (``None``: keep everything)."""
        if seconds is not None and not seconds > 0:
            raise ValueError(f"ground truth retention must be > 0 s or None, got {seconds}")
        with self._lock:
            self._retain_ns = None if seconds is None else int(seconds * 1e9)

    def append(self, record: GroundTruthFrame) -> None:
        """Add one tick (ticks arrive in time order)."""
        with self._lock:
            self._records.append(record)
            self._times.append(record.host_time_ns)
            self.appended += 1
            if self._retain_ns is not None:
                expired = bisect.bisect_left(self._times, record.host_time_ns - self._retain_ns)
                if expired >= _TRIM_BATCH:
                    del self._records[:expired]
                    del self._times[:expired]
                    self.dropped += expired

    def __len__(self) -> int:
        with self._lock:
            return len(self._records)

    def frames(self) -> list[GroundTruthFrame]:
        """A snapshot of all records so far."""
        with self._lock:
            return list(self._records)

    def since(self, count: int) -> list[GroundTruthFrame]:
        """The records appended after the first ``count`` (those still kept): a follower's increment."""
        with self._lock:
            start = max(0, count - self.dropped)
            return self._records[start:]

    def last(self) -> GroundTruthFrame | None:
        """The newest record, ``None`` before the first."""
        with self._lock:
            return self._records[-1] if self._records else None

    def lookup(self, time_ns: int, tolerance_ns: int) -> GroundTruthFrame | None:
        """The record nearest ``time_ns`` if within ``tolerance_ns``, else ``None``."""
        with self._lock:
            times = np.asarray(self._times, dtype=np.int64)
            if len(times) == 0:
                return None
            i = int(np.searchsorted(times, time_ns))
            best = min((j for j in (i - 1, i) if 0 <= j < len(times)), key=lambda j: abs(int(times[j]) - time_ns))
            return self._records[best] if abs(int(times[best]) - time_ns) <= tolerance_ns else None

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field stacked over records (``frame_index (T,)``, ``angles (T, 16, 3)``, ...)."""
        records = self.frames()
        if not records:
            raise ValueError("ground truth is empty: no frame was produced yet")
        return {name: np.stack([np.asarray(getattr(r, name)) for r in records]) for name in _FIELDS}

    def event_counts(self) -> dict[str, int]:
        """How many (frame, IMU) pairs had each event so far."""
        events = np.concatenate([r.events for r in self.frames()]) if len(self) else np.zeros(0, np.int8)
        return {name: int(np.count_nonzero(events == code)) for code, name in enumerate(EVENT_NAMES)}

    def save(self, path: str | Path) -> None:
        """Write everything to an ``.npz`` file."""
        np.savez_compressed(
            path, hand=np.array(self.hand.value), rate_hz=np.array(self.rate_hz), port_imus=self.port_imus,
            **self.arrays(), **self.wearing.to_arrays(),
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> "GroundTruth":
        """Read a file written by ``save``; ``ValueError`` naming the file if a field is missing."""
        with np.load(path) as data:
            arrays = dict(data)
        try:
            truth = cls(SimulatedWearing.from_arrays(arrays), str(arrays["hand"]), float(arrays["rate_hz"]), arrays["port_imus"])
            columns = [arrays[name] for name in _FIELDS]
        except KeyError as exc:
            raise ValueError(f"{path}: not a simulator ground-truth file (missing {exc.args[0]!r})") from None
        for values in zip(*columns):
            truth.append(GroundTruthFrame(int(values[0]), int(values[1]), *values[2:]))
        return truth
