"""The ``sim`` source: a simulated glove on ptys, read through the real serial driver."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuHealth
from fsglove_sdk.driver.config import GloveConfig, SyncConfig
from fsglove_sdk.driver.source import SerialGloveSource
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.sim.glove import SimulatedGlove
from fsglove_sdk.sim.ground_truth import GroundTruth
from fsglove_sdk.sim.imu_model import NoiseProfile
from fsglove_sdk.sim.motion import Motion


def calibration_motion(hand: HandSide | str, seed: int, free_s: float, rate_hz: float = 100.0) -> tuple[Motion, dict[str, int], dict[int, int]]:
    """Subject ``seed`` calibrating (their own shape) and then ``free_s`` seconds of use.

    Returns the motion; where a guided user waits, step name → motion sample (the end of each
    step, and ``"solved"`` at the end of the calibration); and the waits where it keeps moving
    (the functional motion's end → its start, see ``SimulatedGlove``'s ``moving_waits``).
    """
    from fsglove_sdk.hand.resolve import load_hand_model
    from fsglove_sdk.sim.calibration_user import calibration_then_free_motion, subject_betas

    model = load_hand_model(hand)
    motion, performance = calibration_then_free_motion(model, subject_betas(seed, model.num_betas), seed, free_s, rate_hz=rate_hz)
    waits = {name: end for name, (_, end) in performance.spans.items()}
    start, end = performance.spans["functional"]
    return motion, {**waits, "solved": len(performance.motion)}, {end: start}

_SPEC_KEYS = {"seed": int, "rate": int, "duration": float, "profile": str, "script": str, "latency_ms": float}
SCRIPTS = ("free", "calibration", "guided")


END_GRACE_S = 10.0
"""How long after its scheduled end a finite simulated run is ended regardless."""

DRAIN_IDLE_S = 0.2
"""No sample for this long after the glove's last write: the reader has read everything."""


class SimulatedGloveSource(Source):
    """Frames of a ``SimulatedGlove`` as the ``SerialGloveSource`` decodes and synchronizes them.

    The glove streams on 16 pty pairs; the serial driver opens them by path, so every
    frame passes through the real codec, reader threads and synchronizer. A finite run
    ends ``frames()`` once the glove has written its last tick and the synchronizer had
    time to release the last frame.

    Args:
        hand: ``"right"`` or ``"left"``.
        seed: Seed of the whole simulation.
        rate_hz: Frame rate, Hz.
        duration_s: Length of the run, ``None`` for endless.
        profile: Noise profile name or ``NoiseProfile``.
        sync: Synchronizer settings for the driver (config defaults if ``None``).
        connect_timeout_s: How long to wait for the driver to open every port before
            streaming starts (so the first tick already reaches it).
        motion: Ground-truth motion to play instead of random use.
        wait_at: Step name → sample of ``motion`` where the simulated user waits until
            ``calibration_captured(step)`` (see ``SimulatedGlove``).
        moving_waits: Those waits where the user keeps moving (``SimulatedGlove``).
    """

    name = "sim"
    description = "simulated glove on virtual serial ports, read by the serial driver"

    def __init__(
        self,
        hand: HandSide | str = HandSide.RIGHT,
        seed: int = 0,
        rate_hz: int = 100,
        duration_s: float | None = None,
        profile: "str | NoiseProfile" = "hi229",
        sync: SyncConfig | None = None,
        connect_timeout_s: float = 5.0,
        motion: Motion | None = None,
        wait_at: dict[str, int] | None = None,
        moving_waits: dict[int, int] | None = None,
    ) -> None:
        waits = dict(wait_at or {})
        self._wait_steps = sorted(waits, key=waits.__getitem__)
        self._released = 0
        self.glove = SimulatedGlove(hand=hand, rate_hz=rate_hz, seed=seed, profile=profile, duration_s=duration_s, motion=motion,
                                    wait_at=list(waits.values()), moving_waits=moving_waits)  # fmt: skip
        self.glove.open()
        try:
            self.serial = SerialGloveSource(self.glove.config(sync))
            self._wait_connected(connect_timeout_s)
            self.glove.start()
        except BaseException:
            if hasattr(self, "serial"):
                self.serial.close()
            self.glove.stop()
            raise
        self._closed = threading.Event()
        self._watcher = threading.Thread(target=self._close_when_done, name="fsglove-sim-watch", daemon=True)
        self._watcher.start()

    @classmethod
    def from_spec(cls, spec: str) -> "SimulatedGloveSource":
        """``""``, ``"left"``, ``"right,seed=3,rate=100,duration=10,profile=hi229,script=calibration"``.

        ``script=calibration`` plays a simulated user calibrating (subject ``seed``) and then
        ``duration`` seconds (default 20) of free use, in real time whatever the consumer does;
        ``script=guided`` is the same user following the app: it holds each pose until the
        consumer reports it captured (``calibration_captured``) and waits for the solve, as
        ``fsglove calibrate`` and ``fsglove view`` do. ``script=free`` (default) is random use.
        ``latency_ms`` sets how long the driver's synchronizer waits for a late IMU (``[sync]
        latency_ms``): a long wait keeps every IMU fresh through a busy machine's stalls, at that latency.
        """
        kwargs: dict[str, object] = {}
        for i, part in enumerate(p.strip() for p in spec.split(",") if p.strip()):
            key, eq, value = part.partition("=")
            if not eq and i == 0:
                kwargs["hand"] = HandSide.parse(part)
                continue
            if key not in _SPEC_KEYS:
                raise ValueError(f"sim source: unknown option {key!r} in {spec!r}; use hand first, then {sorted(_SPEC_KEYS)}")
            try:
                kwargs[{"rate": "rate_hz", "duration": "duration_s"}.get(key, key)] = _SPEC_KEYS[key](value)
            except ValueError:
                raise ValueError(f"sim source: {key}={value!r} is not a valid {_SPEC_KEYS[key].__name__}") from None
        if "latency_ms" in kwargs:
            latency_ms = float(kwargs.pop("latency_ms"))  # type: ignore[arg-type]
            if latency_ms < 0:
                raise ValueError(f"sim source: latency_ms={latency_ms:g} must be >= 0")
            kwargs["sync"] = SyncConfig(latency_ms=latency_ms)
        script = kwargs.pop("script", "free")
        if script not in SCRIPTS:
            raise ValueError(f"sim source: script={script!r}; use one of {list(SCRIPTS)}")
        if script in ("calibration", "guided"):
            motion, waits, moving = calibration_motion(
                kwargs.get("hand", HandSide.RIGHT), int(kwargs.get("seed", 0)), float(kwargs.pop("duration_s", 20.0) or 20.0),
                float(kwargs.get("rate_hz", 100)),
            )  # fmt: skip
            kwargs["motion"] = motion
            if script == "guided":
                kwargs["wait_at"], kwargs["moving_waits"] = waits, moving
        return cls(**kwargs)  # type: ignore[arg-type]

    def _wait_connected(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not all(h.connected for h in self.serial.health()):
            if time.monotonic() > deadline:
                down = [h.port for h in self.serial.health() if not h.connected]
                raise TimeoutError(f"sim source: the serial driver did not open {down} within {timeout_s:g} s")
            time.sleep(0.01)

    @property
    def config(self) -> GloveConfig:
        """The glove config the serial driver reads the simulated ports with."""
        return self.serial.config

    @property
    def ground_truth(self) -> GroundTruth:
        """The truth behind every tick the glove wrote (keyed by host write time)."""
        return self.glove.ground_truth

    def _close_when_done(self) -> None:
        # A finite run also ends by its schedule: a device process that stopped reporting must
        # not leave frames() waiting forever.
        total = self.glove.total_frames
        start = time.monotonic()
        while not self._closed.is_set():
            # A guided user's waits lengthen the run by the ticks waited.
            end_by = None if total is None else start + (total + self.glove.waited_ticks) / self.glove.rate_hz + END_GRACE_S
            overdue = end_by is not None and time.monotonic() > end_by
            if overdue and not self.glove.finished:
                self.glove.error = self.glove.error or TimeoutError(
                    f"simulated glove: the device process had not finished {END_GRACE_S:g} s after the run's end")
            if self.glove.wait(0.1) or overdue:
                self._drain(end_by)
                self.serial.close()
                return

    def _drain(self, end_by: float | None) -> None:
        """Wait until the reader has taken every written byte and the last frame is released.

        On a busy machine the reader can be seconds behind the device; closing the ports as
        soon as the glove finished would discard ticks that were written and never read.
        The reader is drained once no sample has arrived for ``DRAIN_IDLE_S``; then the last
        frame still needs its synchronizer deadline. ``end_by`` bounds the whole wait.
        """
        cfg = self.serial.config
        release_s = 3 / cfg.rate_hz + (cfg.sync.slop_ms + cfg.sync.latency_ms) / 1000.0 + 0.1
        while not self._closed.is_set():
            last_ns = max(h.last_seen_ns for h in self.serial.health())
            idle_s = (time.monotonic_ns() - last_ns) / 1e9
            if idle_s >= DRAIN_IDLE_S or (end_by is not None and time.monotonic() > end_by):
                break
            self._closed.wait(DRAIN_IDLE_S - idle_s)
        self._closed.wait(release_s)

    def calibration_captured(self, step: str) -> None:
        """The guided user moves on: past the hold just captured, or into use after ``"solved"``.

        A step reported twice (a redo) moves it on once; one it does not wait for releases nothing.
        """
        if step in self._wait_steps[self._released:]:
            for _ in range(self._wait_steps.index(step, self._released) + 1 - self._released):
                self.glove.go_on()
                self._released += 1

    def frames(self) -> Iterator[GloveFrame]:
        """Synchronized frames from the driver; ends when the run is over or the source is closed."""
        return self.serial.frames()

    def health(self) -> list[ImuHealth]:
        """Per-IMU health from the serial driver."""
        return self.serial.health()

    def close(self) -> None:
        """Stop the driver and the glove. Idempotent."""
        self._closed.set()
        self.serial.close()
        self.glove.stop()
        self._watcher.join(timeout=2.0)
