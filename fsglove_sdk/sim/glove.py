"""A simulated FSGlove: HI229 0x91 frames on 16 virtual serial ports (pty pairs), or into files.

Each port is a pty pair: the simulator writes the master end, and the slave's path
(``/dev/pts/N``) is what a serial reader opens, exactly like ``/dev/ttyCH9344USB*``.
The slave fd stays open in the simulator so a reader can open and close the path
freely. The frames are computed here and written by a **separate process**
(``pty_writer``) at real time, like a real glove whose timing does not depend on
the PC: a busy consumer in this process cannot delay the device. That process
reports the host time of every tick it wrote, which becomes the ground truth.

Each IMU stamps frames with its own u32 ms clock: a per-IMU offset plus the tick time,
jittered by an integer in ±``timestamp_jitter_ms`` (the HI229 counts whole ms).
Injected faults, recorded per (tick, IMU) in the ground truth: lost frames (not
written), corrupted frames (one payload byte flipped, so the CRC check fails exactly
once), and overflow (not written because nobody drains the port).

Frames never contain a second ``5A A5`` sync pattern: values are nudged by a few
float32 ulps when one appears, so a reader joining mid-stream or resynchronising after
a corrupted frame never takes payload bytes for a header and the counters stay exact.
"""

from __future__ import annotations

import os
import queue
import subprocess
import threading
import tty
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, HandSide
from fsglove_sdk.driver.config import GloveConfig, PortConfig, SyncConfig, dump_config, required_baud
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.hand.resolve import load_hand_model
from fsglove_sdk.protocol.hi229 import HEADER_SIZE, SYNC, encode_imusol
from fsglove_sdk.rotations import quat_to_euler_xyz
from fsglove_sdk.sim.ground_truth import CORRUPTED, DROPPED, OVERFLOW, SENT, GroundTruth, GroundTruthFrame
from fsglove_sdk.sim.imu_model import ImuSimulator, NoiseProfile, draw_wearing, get_profile
from fsglove_sdk.sim.motion import Motion, MotionSpec, generate_motion
from fsglove_sdk.sim.pty_writer import REPORT, encode_chunk, start_writer

CHUNK_S = 1.0
"""Seconds of frames the producer computes at a time."""

_AHEAD_CHUNKS = 3

PRECOMPUTE_S = 180.0
"""Runs up to this long are computed whole before streaming starts."""

WAIT_CHUNK_TICKS = 10
"""Ticks per chunk while the simulated user waits: small, so ``go_on`` takes effect within a few chunks."""


def encode_sync_free(imu: int, timestamp_ms: int, quat: np.ndarray, acc: np.ndarray, gyro: np.ndarray,
                     mag: np.ndarray, euler: np.ndarray) -> tuple[bytes, np.ndarray]:  # fmt: skip
    """An 82-byte 0x91 frame with no ``5A A5`` after its start, and the quaternion it carries.

    Values are scaled by ``1 + k·2e-7`` (and the pressure field set to ``k/100``) for the
    first ``k`` that gives a clean frame. When the pattern sits in the id or timestamp,
    which are never altered, the plain frame is returned as it is (``corrupt_frame`` then
    declines to corrupt it).
    """
    for k in range(16):
        s = 1.0 + k * 2e-7
        frame = encode_imusol(imu, timestamp_ms, quat * s, acc * s, gyro * s, mag * s, euler * s, k / 100.0)
        if frame.find(SYNC, 1) < 0:
            return frame, quat * s
    return encode_imusol(imu, timestamp_ms, quat, acc, gyro, mag, euler), quat


def corrupt_frame(frame: bytes, rng: np.random.Generator, tries: int = 32) -> bytes | None:
    """``frame`` with one payload byte XOR-ed by a random non-zero mask, or ``None``.

    Only payload bytes change (never sync, length or CRC), and the result has no ``5A A5``
    after its start, so a decoder counts exactly one CRC error and resynchronises on the
    next frame. ``None`` when no such flip was found in ``tries`` draws.
    """
    for _ in range(tries):
        out = bytearray(frame)
        out[int(rng.integers(HEADER_SIZE, len(frame)))] ^= int(rng.integers(1, 256))
        if out.find(SYNC, 1) < 0:
            return bytes(out)
    return None


class PtyPort:
    """One virtual serial port: a raw pty pair; the writer process writes its master."""

    def __init__(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        # Raw mode: no echo, no CR/LF translation, no signals — binary frames pass unchanged.
        tty.setraw(self.slave_fd)
        self.path = os.ttyname(self.slave_fd)

    def close(self) -> None:
        """Close both ends. Idempotent: a descriptor number is closed once, never after its reuse."""
        for fd in (self.master_fd, self.slave_fd):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master_fd = self.slave_fd = -1


@dataclass(frozen=True)
class _Tick:
    frames: list[bytes]
    record: GroundTruthFrame


class SimulatedGlove:
    """A simulated 16-IMU glove on pty pairs (``start``) or into files (``render_to_files``).

    Args:
        hand: ``"right"`` or ``"left"``.
        rate_hz: Frame rate, Hz.
        seed: Everything random (wearing, motion, noise, faults, port map) follows from it.
        profile: Noise profile name or ``NoiseProfile``.
        duration_s: Stop after this long; ``None`` runs until ``stop()``.
        motion: A ground-truth motion to play (its length bounds the run); random if ``None``.
        wait_at: Samples of ``motion`` at which the simulated user waits, holding the previous
            sample's pose while the glove keeps streaming, until ``go_on()`` releases that wait
            (as a user holds a pose until the app says it is captured, or waits for a solve).
            Releases count in order: a wait released before it is reached is not waited at.
        moving_waits: Waits of ``wait_at`` (sample → the sample its span started at) where the
            user keeps moving instead of holding still: it plays the span back and forth (a
            continuous motion) until released, as a user told "keep moving" does.
        motion_spec: Segment mix and rate bounds for random motion.
        glove_id: Id written to the config; ``sim-<hand>-<seed>`` if ``None``.
    """

    def __init__(
        self,
        hand: HandSide | str = HandSide.RIGHT,
        rate_hz: int = 100,
        seed: int = 0,
        profile: "str | NoiseProfile" = "hi229",
        duration_s: float | None = None,
        motion: Motion | None = None,
        motion_spec: MotionSpec | None = None,
        glove_id: str | None = None,
        wait_at: Sequence[int] = (),
        moving_waits: Mapping[int, int] | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"SimulatedGlove: rate_hz must be > 0, got {rate_hz}")
        if duration_s is not None and duration_s <= 0:
            raise ValueError(f"SimulatedGlove: duration_s must be > 0, got {duration_s}")
        waits = tuple(sorted(int(w) for w in wait_at))
        if waits and (motion is None or not 0 < waits[0] <= waits[-1] <= len(motion)):
            raise ValueError(f"SimulatedGlove: wait_at={list(waits)} needs a motion with more samples than that")
        moving = dict(moving_waits or {})
        if any(w not in waits or not 0 <= start < w - 1 for w, start in moving.items()):
            raise ValueError(f"SimulatedGlove: moving_waits={moving} must map waits of wait_at to earlier samples")
        self.hand = HandSide.parse(hand)
        self.rate_hz = int(rate_hz)
        self.seed = int(seed)
        self.profile = get_profile(profile)
        self.glove_id = glove_id or f"sim-{self.hand.value}-{self.seed}"
        rng_wearing, rng_motion, rng_noise, rng_events, rng_ports = (
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(5)
        )
        self._rng_motion, self._rng_events = rng_motion, rng_events
        self.wearing = draw_wearing(self.profile, rng_wearing, self.hand)
        self.port_imus = rng_ports.permutation(NUM_IMUS)
        """IMU carried by each port: port ``p`` carries IMU ``port_imus[p]``."""
        self._imu = ImuSimulator(self.wearing, self.profile, rng_noise, self.rate_hz)
        self._motion = motion
        self._frames = model_joint_frames(load_hand_model(self.hand))
        self._spec = replace(motion_spec or MotionSpec(), duration_s=CHUNK_S, rate_hz=float(self.rate_hz))
        total = None if duration_s is None else round(duration_s * self.rate_hz)
        if motion is not None:
            total = len(motion) if total is None else min(total, len(motion))
        self.total_frames = total
        """Motion samples the run will play (plus the ticks of any wait), ``None`` for an endless run."""
        self._waits = waits
        self._moving_waits = moving
        self._moving_t = 0
        self._moving_wait_index = -1
        self._moving_last = 0
        self._next_wait = 0
        self._released = 0
        self._played = 0
        self._tick_motion: list[int] = []
        self.waited_ticks = 0
        """Ticks the simulated user spent waiting so far."""
        self.ground_truth = GroundTruth(self.wearing, self.hand, self.rate_hz, self.port_imus)
        self._produced = 0
        self._last_angles: np.ndarray | None = None
        self._last_position: np.ndarray | None = None
        self._ports: list[PtyPort] = []
        self._queue: queue.Queue[list[_Tick] | None] = queue.Queue(maxsize=_AHEAD_CHUNKS)
        self._writer: subprocess.Popen | None = None
        self._sent: dict[int, GroundTruthFrame] = {}
        self._sent_lock = threading.Lock()
        self._stop = threading.Event()
        self._finished = threading.Event()
        self._threads: list[threading.Thread] = []
        self.error: BaseException | None = None
        """What stopped the run early, if anything did."""

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)

    @property
    def port_paths(self) -> list[str]:
        """Slave paths of the 16 ports (empty before ``start``)."""
        return [port.path for port in self._ports]

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer process while it runs."""
        return self._writer.pid if self._writer is not None else None

    @property
    def finished(self) -> bool:
        """True once the writer has written its last tick (or was stopped)."""
        return self._finished.is_set()

    def go_on(self) -> None:
        """Release the next wait of ``wait_at``: the simulated user moves on with the motion there."""
        self._released += 1

    def _pending_wait(self) -> int | None:
        """The next wait not yet passed or released (a motion sample), None when none is left."""
        while self._next_wait < len(self._waits) and (
                self._waits[self._next_wait] < self._played
                or (self._waits[self._next_wait] == self._played and self._released > self._next_wait)):  # fmt: skip
            self._next_wait += 1
        return self._waits[self._next_wait] if self._next_wait < len(self._waits) else None

    def _waiting(self) -> bool:
        return self._pending_wait() == self._played

    def motion_index(self, tick: int) -> int:
        """The ``motion`` sample a tick played (a waiting tick plays the sample before its wait)."""
        return self._tick_motion[tick] if self._tick_motion and tick < len(self._tick_motion) else tick

    def _next_motion(self, n: int) -> Motion:
        if self._motion is not None:
            if self._waiting() and self._played in self._moving_waits:
                return self._keep_moving(n)
            if self._moving_waits and (tail := self._finish_moving(n)) is not None:
                return tail
            self._moving_wait_index = -1
            if self._waiting():
                last = self._motion.slice(self._played - 1, self._played)
                still = np.zeros((n, *last.angle_rates.shape[1:]))
                self.waited_ticks += n
                self._tick_motion += [self._played - 1] * n
                return Motion(np.repeat(last.times_ns, n), np.repeat(last.angles, n, axis=0), still,
                              np.repeat(last.pose, n, axis=0), np.repeat(last.wrist_position, n, axis=0),
                              np.zeros((n, 3)), np.repeat(last.segment, n), last.hand)  # fmt: skip
            motion = self._motion.slice(self._played, self._played + n)
            if self._waits:
                self._tick_motion += range(self._played, self._played + len(motion))
            self._played += len(motion)
            return motion
        spec = replace(self._spec, duration_s=n / self.rate_hz)
        motion = generate_motion(spec, self._rng_motion, self.hand, self._frames, self._last_angles, self._last_position,
                                 self._produced * self.period_ns)  # fmt: skip
        self._last_angles, self._last_position = motion.angles[-1], motion.wrist_position[-1]
        return motion

    def _keep_moving(self, n: int) -> Motion:
        """``n`` ticks of the span before this wait, played back and forth from its end."""
        if self._moving_wait_index != self._next_wait:
            self._moving_wait_index, self._moving_t = self._next_wait, 0
        start, end = self._moving_waits[self._played], self._played
        u = (self._moving_t + np.arange(n)) % (2 * (end - 1 - start))
        backward = u < end - 1 - start
        self._moving_t += n
        return self._replay(np.where(backward, end - 1 - u, start + u - (end - 1 - start)), backward)

    def _finish_moving(self, n: int) -> Motion | None:
        """After a moving wait's release: on forward to the span's end (no jump), then ``None``."""
        if self._moving_wait_index < 0 or self._moving_last >= self._played - 1:
            return None
        index = np.arange(self._moving_last + 1, self._played)[:n]
        return self._replay(index, np.zeros(len(index), dtype=bool))

    def _replay(self, index: np.ndarray, backward: np.ndarray) -> Motion:
        """Samples ``index`` of the motion as waiting ticks (rates turned round where played backward)."""
        self.waited_ticks += len(index)
        self._tick_motion += index.tolist()
        self._moving_last = int(index[-1])
        m = self._motion
        sign = np.where(backward, -1.0, 1.0)[:, None, None]
        return Motion(m.times_ns[index], m.angles[index], sign * m.angle_rates[index], m.pose[index],
                      m.wrist_position[index], m.wrist_acceleration[index], m.segment[index], m.hand)  # fmt: skip

    def _produce(self) -> list[_Tick]:
        """The next chunk of ticks (empty when the run is over)."""
        if self._waiting():
            n = WAIT_CHUNK_TICKS
        else:
            n = round(CHUNK_S * self.rate_hz)
            wait = self._pending_wait()
            if wait is not None:
                n = min(n, wait - self._played)
            if self.total_frames is not None:
                n = min(n, self.total_frames - (self._played if self._motion is not None else self._produced))
        if n <= 0:
            return []
        motion = self._next_motion(n)
        n = len(motion)  # the end of a moving wait can be shorter
        model_R_link = motion.link_rotations()
        r = self._imu.measure(model_R_link, motion.wrist_acceleration)
        euler = np.rad2deg(quat_to_euler_xyz(r.quat))
        p, rng = self.profile, self._rng_events
        lost = rng.random((n, NUM_IMUS)) < p.loss_rate
        corrupt = ~lost & (rng.random((n, NUM_IMUS)) < p.corrupt_rate)
        events = np.where(lost, DROPPED, np.where(corrupt, CORRUPTED, SENT)).astype(np.int8)
        index = self._produced + np.arange(n)
        jitter = rng.integers(-p.timestamp_jitter_ms, p.timestamp_jitter_ms + 1, (n, NUM_IMUS))
        device_ms = (self.wearing.clock_offset_ms + np.round(index * 1000.0 / self.rate_hz).astype(np.int64)[:, None]
                     + jitter) & 0xFFFFFFFF  # fmt: skip
        ticks = []
        for i in range(n):
            ev = events[i].copy()
            sent_quat = r.quat[i].copy()
            frames = []
            for imu in self.port_imus:
                if ev[imu] == DROPPED:
                    frames.append(b"")
                    continue
                frame, sent_quat[imu] = encode_sync_free(int(imu), int(device_ms[i, imu]), r.quat[i, imu], r.acc[i, imu],
                                                         r.gyro[i, imu], r.mag[i, imu], euler[i, imu])  # fmt: skip
                if ev[imu] == CORRUPTED:
                    bad = corrupt_frame(frame, rng)
                    if bad is None:
                        ev[imu] = SENT
                    else:
                        frame = bad
                frames.append(frame)
            record = GroundTruthFrame(
                frame_index=int(index[i]), host_time_ns=-1, device_time_ms=device_ms[i], angles=motion.angles[i],
                pose=motion.pose[i], model_R_link=model_R_link[i], wrist_position=motion.wrist_position[i],
                heading_rad=r.heading_rad[i], quat=sent_quat, events=ev,
            )  # fmt: skip
            ticks.append(_Tick(frames, record))
        self._produced += n
        return ticks

    def open(self) -> "SimulatedGlove":
        """Create the 16 pty pairs without streaming yet (so readers can open them first). Returns ``self``."""
        if not self._ports:
            self._ports = [PtyPort() for _ in range(NUM_IMUS)]
        return self

    def start(self) -> "SimulatedGlove":
        """Open the ports if needed and start streaming at real time from the writer process. Returns ``self``."""
        if self._threads:
            raise RuntimeError("SimulatedGlove.start: already started")
        self.open()
        first = self._produce()
        whole = self.total_frames is not None and self.total_frames <= PRECOMPUTE_S * self.rate_hz
        # A wait's length is up to ``go_on``: the run is computed up to the first wait, and on from there as it streams.
        while whole and not self._waiting() and (ticks := self._produce()):
            first += ticks
        if whole and not self._waiting():
            producer = None
        else:
            producer = threading.Thread(target=self._producer, name="fsglove-sim-producer", daemon=True)
        self._writer = start_writer([port.master_fd for port in self._ports], self.period_ns)
        self._threads = [
            threading.Thread(target=self._feed, args=(first, producer is None), name="fsglove-sim-feed", daemon=True),
            threading.Thread(target=self._collect, name="fsglove-sim-reports", daemon=True),
        ]
        if producer is not None:
            self._threads.append(producer)
        for thread in self._threads:
            thread.start()
        return self

    def _producer(self) -> None:
        try:
            while not self._stop.is_set():
                ticks = self._produce()
                self._put(ticks or None)
                if not ticks:
                    return
        except BaseException as exc:  # the feeder must learn the run ended, whatever happened
            self.error = exc
            self._put(None)

    def _put(self, item: list[_Tick] | None) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def _feed(self, first: list[_Tick], complete: bool) -> None:
        """Stream the ticks to the writer process (its stdin back-pressures this thread)."""
        pipe = self._writer.stdin
        chunk: list[_Tick] | None = first
        index = 0
        try:
            while chunk and not self._stop.is_set():
                with self._sent_lock:
                    for i, tick in enumerate(chunk):
                        self._sent[index + i] = tick.record
                pipe.write(encode_chunk([tick.frames for tick in chunk]))
                pipe.flush()
                index += len(chunk)
                chunk = None if complete else self._next_chunk()
            pipe.write(encode_chunk([]))
            pipe.close()
        except (BrokenPipeError, ValueError, OSError):
            pass  # the writer process ended (stopped): the reports say how far it got

    def _next_chunk(self) -> list[_Tick] | None:
        while not self._stop.is_set():
            try:
                return self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
        return None

    def _collect(self) -> None:
        """Ground truth from the writer's reports: each tick with the host time it was written."""
        pipe = self._writer.stdout
        try:
            while report := pipe.read(REPORT.size):
                if len(report) < REPORT.size:
                    break
                index, host_ns, overflow = REPORT.unpack(report)
                with self._sent_lock:
                    record = self._sent.pop(index)
                if overflow:
                    events = record.events.copy()
                    for p in range(NUM_IMUS):
                        if overflow >> p & 1:
                            events[self.port_imus[p]] = OVERFLOW
                    record = replace(record, events=events)
                self.ground_truth.append(replace(record, host_time_ns=host_ns))
        except BaseException as exc:
            self.error = exc
        finally:
            code = self._writer.wait()
            if code not in (0, -15) and self.error is None and not self._stop.is_set():
                self.error = RuntimeError(f"simulated glove: writer process exited with status {code}")
            self._finished.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the run has written its last tick; False on timeout."""
        return self._finished.wait(timeout_s)

    def stop(self) -> None:
        """Stop streaming (ends the writer process), join the threads and close the ports. Idempotent."""
        self._stop.set()
        writer = self._writer
        if writer is not None and writer.poll() is None:
            writer.terminate()
            try:
                writer.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                writer.kill()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._finished.set()
        for port in self._ports:
            port.close()

    def __enter__(self) -> "SimulatedGlove":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def config(self, sync: SyncConfig | None = None) -> GloveConfig:
        """A ``GloveConfig`` for the running glove's ports (port → IMU map shuffled per seed)."""
        if not self._ports:
            raise RuntimeError("SimulatedGlove.config: open() or start() the glove first, the ports do not exist yet")
        return GloveConfig(
            glove_id=self.glove_id, hand=self.hand, rate_hz=self.rate_hz, baud=required_baud(self.rate_hz) or 921600,
            mode="9axis", sync=sync or SyncConfig(),
            ports=tuple(PortConfig(url=port.path, imu=int(imu)) for port, imu in zip(self._ports, self.port_imus)),
            source=f"<simulated glove {self.glove_id}>",
        )  # fmt: skip

    def write_config(self, path: str | Path, sync: SyncConfig | None = None) -> Path:
        """Write ``config()`` as TOML to ``path``; returns the path."""
        path = Path(path)
        path.write_text(dump_config(self.config(sync)), encoding="utf-8")
        return path

    def render_to_files(self, directory: str | Path, duration_s: float | None = None) -> GroundTruth:
        """Write the run faster than real time: ``port_XX.bin`` per port and ``ground_truth.npz``.

        Host times are the simulated schedule (tick ``k`` at ``k`` periods, ns). The files
        are raw serial byte streams for codec and driver replay tests; a serial URL cannot
        open them. Use a fresh glove: this consumes the run ``start`` would stream. Nobody
        waits for a file: ``wait_at`` is skipped.
        """
        self._released = len(self._waits)
        if self._ports:
            raise RuntimeError("SimulatedGlove.render_to_files: the glove is streaming on ptys")
        if duration_s is not None:
            limit = round(duration_s * self.rate_hz)
            self.total_frames = limit if self.total_frames is None else min(limit, self.total_frames)
        if self.total_frames is None:
            raise ValueError("render_to_files: give duration_s (the glove has no duration)")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        streams = [bytearray() for _ in range(NUM_IMUS)]
        while ticks := self._produce():
            for tick in ticks:
                for stream, frame in zip(streams, tick.frames):
                    stream += frame
                self.ground_truth.append(replace(tick.record, host_time_ns=tick.record.frame_index * self.period_ns))
        for p, stream in enumerate(streams):
            (directory / f"port_{p:02d}.bin").write_bytes(bytes(stream))
        self.ground_truth.save(directory / "ground_truth.npz")
        return self.ground_truth
