"""The ``serial`` source: serial reader + synchronizer + a bounded frame queue."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

from fsglove_sdk.datamodel import GloveFrame, ImuHealth
from fsglove_sdk.driver.config import GloveConfig, bundled_config, load_config
from fsglove_sdk.driver.serial_reader import SerialGloveReader
from fsglove_sdk.frame_queue import FrameQueue
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.sync import ImuSynchronizer, PackedFrame


class SerialGloveSource(Source):
    """Glove frames from the HI229s on the serial ports of a glove config.

    The reader thread pushes each sample's raw IMUSOL item into one
    ``ImuSynchronizer`` and, after every wake-up, flushes it; it sleeps no later
    than the synchronizer's next deadline, so frames keep coming when IMUs stall.
    One thread does all of it. Frames wait in a bounded queue as ``PackedFrame``s;
    when the consumer falls behind the oldest frames are dropped and counted in
    ``frames_dropped``. ``frames()`` turns them into ``GloveFrame``s; the glove
    server takes ``packed_frames()`` instead and never builds per-sample objects.
    A source is read through one of the two.

    Args:
        config: A ``GloveConfig``, or a path to a glove TOML file.
        queue_size: Frames buffered for ``frames()``.
        start: Open the ports now (else call ``start()``).
    """

    name = "serial"
    description = "HI229 IMUs on serial ports (CH9344 board, or any pyserial URL)"

    def __init__(self, config: GloveConfig | str | Path, *, queue_size: int = 256, start: bool = True) -> None:
        self.config = config if isinstance(config, GloveConfig) else load_config(config)
        cfg = self.config
        self.sync = ImuSynchronizer(
            cfg.rate_hz,
            cfg.sync.slop_ns,
            cfg.sync.stale_limit_ns,
            cfg.hand,
            cfg.glove_id,
            latency_ns=cfg.sync.latency_ns,
            imus=[p.imu for p in cfg.ports],
        )
        self.reader = SerialGloveReader(cfg, on_item=self._on_item, on_wake=self._on_wake)
        self._queue: FrameQueue[PackedFrame] = FrameQueue(queue_size)
        self._closed = threading.Event()
        self._started = False
        if start:
            self.start()

    @classmethod
    def from_spec(cls, spec: str) -> "SerialGloveSource":
        """``serial:glove.toml`` (a config file) or ``serial:right`` / ``serial:left`` (shipped configs)."""
        spec = spec.strip()
        if not spec:
            raise ValueError("serial source needs a config: 'serial:glove.toml', 'serial:right' or 'serial:left'")
        if spec.lower() in ("right", "left") and not Path(spec).exists():
            return cls(bundled_config(spec))
        return cls(spec)

    def start(self) -> None:
        """Open the ports and start the threads."""
        if self._started or self._closed.is_set():
            return
        self._started = True
        self.reader.start()

    def frames(self) -> Iterator[GloveFrame]:
        """Synchronized frames as they are completed; ends when the source is closed."""
        return (f.to_glove_frame() for f in self._queue)

    def packed_frames(self) -> Iterator[PackedFrame]:
        """The same frames as the synchronizer closed them (see ``PackedFrame``)."""
        return iter(self._queue)

    def health(self) -> list[ImuHealth]:
        """Per-IMU health from the reader (16 entries)."""
        return self.reader.health()

    def close(self) -> None:
        """Stop the ports and threads; ``frames()`` ends after the queued frames. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        self.reader.stop()
        self._queue.close()

    @property
    def frames_dropped(self) -> int:
        """Frames lost because the consumer fell ``queue_size`` frames behind."""
        return self._queue.dropped

    def _on_item(self, imu: int, device_ns: int, host_ns: int, seq: int, item: bytes) -> None:
        frames = self.sync.push_item(imu, device_ns, host_ns, seq, item)
        if frames:
            self._queue.put_many(frames)

    def _on_wake(self, now_ns: int) -> int | None:
        frames = self.sync.flush_packed(now_ns)
        if frames:
            self._queue.put_many(frames)
        return self.sync.next_deadline_ns()
