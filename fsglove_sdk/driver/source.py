"""The ``serial`` source: serial reader + synchronizer + a bounded frame queue."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

from fsglove_sdk.datamodel import GloveFrame, ImuHealth, ImuSample
from fsglove_sdk.driver.config import GloveConfig, bundled_config, load_config
from fsglove_sdk.driver.serial_reader import SerialGloveReader
from fsglove_sdk.frame_queue import FrameQueue
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.sync import ImuSynchronizer


class SerialGloveSource(Source):
    """Glove frames from the HI229s on the serial ports of a glove config.

    The port threads push samples into one ``ImuSynchronizer`` (under a lock); a
    ticker thread calls ``flush`` once a period so frames keep coming when IMUs
    stall. Frames wait in a bounded queue; when the consumer falls behind the
    oldest frames are dropped and counted in ``frames_dropped``.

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
        self.reader = SerialGloveReader(cfg, self._on_sample)
        self._queue: FrameQueue[GloveFrame] = FrameQueue(queue_size)
        self._sync_lock = threading.Lock()
        self._closed = threading.Event()
        self._ticker: threading.Thread | None = None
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
        if self._ticker is not None or self._closed.is_set():
            return
        self.reader.start()
        self._ticker = threading.Thread(target=self._tick, name="fsglove-serial-sync", daemon=True)
        self._ticker.start()

    def frames(self) -> Iterator[GloveFrame]:
        """Synchronized frames as they are completed; ends when the source is closed."""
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
        if self._ticker is not None:
            self._ticker.join()
        self._queue.close()

    @property
    def frames_dropped(self) -> int:
        """Frames lost because the consumer fell ``queue_size`` frames behind."""
        return self._queue.dropped

    def _on_sample(self, sample: ImuSample) -> None:
        with self._sync_lock:
            frames = self.sync.push(sample)
            if frames:
                self._queue.put_many(frames)

    def _tick(self) -> None:
        # Sleep until the synchronizer's next deadline, not a fixed period: a frame held for a
        # lost sample then leaves at its deadline instead of up to a period after it.
        period_s = 1.0 / self.config.rate_hz
        wait_s = period_s
        while not self._closed.wait(wait_s):
            with self._sync_lock:
                now = time.monotonic_ns()
                frames = self.sync.flush(now)
                if frames:
                    self._queue.put_many(frames)
                deadline = self.sync.next_deadline_ns()
            # flush() emits strictly after the deadline, hence the extra microsecond.
            wait_s = period_s if deadline is None else min(period_s, max(0.0, (deadline - now) / 1e9 + 1e-6))

