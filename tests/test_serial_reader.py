"""SerialGloveReader and SerialGloveSource over real pty pairs and a local TCP server."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS, ImuSample, ImuStatus
from fsglove_sdk.driver.config import GloveConfig, PortConfig, SyncConfig
from fsglove_sdk.driver.serial_reader import SerialGloveReader
from fsglove_sdk.driver.source import SerialGloveSource
from fsglove_sdk.protocol.hi229 import encode_imusol
from fsglove_sdk.sim.pty_writer import REPORT, encode_chunk, start_writer

sys.path.insert(0, str(Path(__file__).parent))
from ptys import PtyPair, point_link  # noqa: E402

RATE = 100
PERIOD_MS = 10
WARMUP_TICKS = 20


def glove_config(urls: list[str], imus: list[int], **sync) -> GloveConfig:
    return GloveConfig(
        glove_id="test-glove",
        hand="right",
        rate_hz=RATE,
        baud=115200,
        mode="9axis",
        sync=SyncConfig(**sync) if sync else SyncConfig(),
        ports=tuple(PortConfig(url=u, imu=k) for u, k in zip(urls, imus)),
        source="test",
    )


def wait_for(predicate, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def quat_for(k: int, n: int) -> np.ndarray:
    a = 0.001 * n + 0.1 * k
    return np.array([np.cos(a), np.sin(a), 0.0, 0.0])


class TickWriter:
    """Writes frame ``n`` of every IMU each 10 ms from a process of its own (the glove is a device:
    it must not share this process's interpreter with the reader it feeds)."""

    def __init__(self, ptys, imus, bases, n_ticks, skip=frozenset(), corrupt=frozenset(), held=None):
        """``held``: ``(ports, start, end)``, those ports' frames of ticks ``start..end-1`` written
        together at tick ``end`` (a USB hub or a kernel worker that delivers them late)."""
        ticks = []
        for n in range(n_ticks):
            frames = []
            for k in imus:
                if (k, n) in skip:
                    frames.append(b"")
                    continue
                ts = (bases[k] + n * PERIOD_MS) % (1 << 32)
                # The id byte deliberately disagrees with the config: the port decides the index.
                frame = bytearray(encode_imusol(200 + k, ts, quat_for(k, n), gyro=(k, -n, 0.5)))
                if (k, n) in corrupt:
                    frame[6 + 30] ^= 0x40
                frames.append(bytes(frame))
            ticks.append(frames)
        if held is not None:
            ports, start, end = held
            for p in ports:
                ticks[end][p] = b"".join(ticks[n][p] for n in range(start, end + 1))
                for n in range(start, end):
                    ticks[n][p] = b""
        self._chunk = encode_chunk(ticks) + encode_chunk([])
        self._proc = start_writer([p.master_fd for p in ptys], PERIOD_MS * 1_000_000)

    def start(self) -> None:
        self._proc.stdin.write(self._chunk)
        self._proc.stdin.close()

    def join(self) -> tuple[np.ndarray, np.ndarray]:
        """Wait for the last tick. Per tick: the lateness of its writes against the writer's
        schedule (ns), and whether a port's buffer was still full (a frame the device never sent)."""
        reports = self._proc.stdout.read()  # the tick reports, until the last tick is written
        self._proc.wait(30)
        ticks = np.array(list(REPORT.iter_unpack(reports[: len(reports) // REPORT.size * REPORT.size])), dtype=np.int64)
        scheduled = ticks[:, 0] * PERIOD_MS * 1_000_000
        return ticks[:, 1] - scheduled - np.min(ticks[:, 1] - scheduled), ticks[:, 2] != 0


def ticks_written_late(written: tuple[np.ndarray, np.ndarray], wait_ns: int) -> int:
    """Of ``TickWriter.join``'s report, the ticks the device wrote later than a frame waits
    (``wait_ns``) or could not send (a full port): lost to the device, not to the reader."""
    late, unsent = written
    return int(np.count_nonzero((late > wait_ns) | unsent))


def test_source_over_16_ptys_flags_exactly_the_lost_samples():
    rng = np.random.default_rng(1234)
    n_ticks = 300  # 3 s at 100 Hz
    imus = [12, 7, 0, 9, 10, 6, 8, 11, 4, 13, 5, 15, 2, 1, 14, 3]
    bases = {k: int(rng.integers(0, 1 << 31)) for k in range(NUM_IMUS)}
    bases[3] = (1 << 32) - 1500  # wraps after 1.5 s
    inner = [(k, n) for k in range(NUM_IMUS) for n in range(WARMUP_TICKS, n_ticks - 5)]
    lost = rng.random(len(inner)) < 0.01
    skip = {kn for kn, x in zip(inner, lost) if x}
    pool = [kn for kn in inner if kn not in skip]
    corrupt = {pool[i] for i in rng.choice(len(pool), 6, replace=False)}
    missing = skip | corrupt

    ptys = [PtyPair() for _ in range(NUM_IMUS)]
    try:
        # A generous latency: on a loaded 2-core machine a reader thread can starve for
        # tens of ms (once seen beyond 60 ms), and only a stalled stream waits for it (lost
        # samples do not).
        source = SerialGloveSource(glove_config([p.path for p in ptys], imus, latency_ms=150.0))
        assert wait_for(lambda: all(h.connected for h in source.health()))
        writer = TickWriter(ptys, imus, bases, n_ticks, skip, corrupt)
        writer.start()

        def close_after_the_last_tick() -> None:
            # A starved reader can still have the last ticks in the ports when the writer ends, so
            # a fixed wait could cut them off (closing 0.5 s after the writer, the suite beside
            # this test twice left 32 and 19 of the 280 ticks without a frame): the source closes
            # once every tick has made its frame, or after a deadline.
            written.append(writer.join())
            wait_for(lambda: source.sync.counters()["frames_emitted"] >= n_ticks, 20.0)
            source.close()

        written: list[tuple[np.ndarray, np.ndarray]] = []
        threading.Thread(target=close_after_the_last_tick, daemon=True).start()
        frames = list(source.frames())
        health = source.health()
    finally:
        source.close()
        for p in ptys:
            p.close()

    by_tick, mixed, mixed_ticks, delivered = {}, [], set(), set()
    for f in frames:
        for k in np.flatnonzero(f.fresh):
            assert f.samples[k].imu == k and f.samples[k].status == ImuStatus.OK
            sample = (k, (f.samples[k].device_time_ns // 1_000_000 - bases[k]) // PERIOD_MS)
            assert sample not in delivered, f"IMU {k}'s sample of tick {sample[1]} delivered twice"
            delivered.add(sample)
        if not f.fresh.any():
            continue  # the stream ended: the grid runs on until the IMUs are MISSING
        ticks = {(f.samples[k].device_time_ns // 1_000_000 - bases[k]) // PERIOD_MS for k in np.flatnonzero(f.fresh)}
        if min(ticks) < WARMUP_TICKS:
            continue
        if len(ticks) > 1:
            # One IMU's samples assigned a tick off while its clock offset settles or after a starved
            # reader read a run of them late (seen for 5 frames just after the warm-up and for 10
            # mid-stream beside two busy processes). Never a sample repeated (asserted above); the
            # exact checks below take the frames of one tick.
            mixed.append(f.seq)
            mixed_ticks |= ticks
            continue
        (n,) = ticks
        assert n not in by_tick
        by_tick[n] = f

    assert len(mixed) <= 0.05 * n_ticks, f"frames mixing ticks: {mixed}"
    without = sorted(set(range(WARMUP_TICKS, n_ticks)) - set(by_tick) - mixed_ticks)
    # The device is a process of its own: descheduled past the synchronizer's wait (seen once in
    # the full suite, a run of ~25 ticks), it sends those ticks too late for their frames.
    written_late = ticks_written_late(written[0], source.sync.wait_ns)
    assert len(by_tick) >= 0.99 * n_ticks - WARMUP_TICKS - 2 * len(mixed) - written_late, (without, written_late, source.sync.counters())
    # The first ticks are a warm-up: on a loaded machine the 16 threads may first be
    # scheduled late, before the per-IMU clock offsets have settled. No loss is injected there.
    extra = 0
    for n, f in by_tick.items():
        if n < WARMUP_TICKS or n in mixed_ticks:
            continue
        expect = {k for k in range(NUM_IMUS) if (k, n) in missing}
        stale = set(np.flatnonzero(~f.fresh).tolist())
        # Every lost sample is stale; any other stale slot is a sample that came after its frame's
        # deadline (a starved reader), and each of those is counted by the synchronizer.
        assert expect <= stale, f"tick {n}: IMUs {sorted(expect - stale)} lost but fresh"
        extra += len(stale - expect)
        for k in np.flatnonzero(f.fresh):
            s = f.samples[k]
            assert np.allclose(s.quat, quat_for(k, n), atol=1e-6)
            assert np.allclose(s.gyro, (k, -n, 0.5), atol=1e-4)
        for k in expect:
            held = max(m for m in range(n) if (k, m) in delivered)  # its last reading that made a frame
            age_ms = (n - held) * PERIOD_MS  # past the 200-ms stale limit (after a device stall): MISSING
            statuses = {ImuStatus.STALE} if age_ms < 190 else {ImuStatus.MISSING} if age_ms > 210 else {ImuStatus.STALE, ImuStatus.MISSING}
            assert f.samples[k].status in statuses, (n, k, age_ms, f.samples[k].status)
            assert np.allclose(f.samples[k].quat, quat_for(k, held), atol=1e-6)
    sync = source.sync
    assert extra <= sync.late_dropped + sync.outside_slop + sync.superseded, (extra, sync.counters())
    device_times = sorted(f.samples[3].device_time_ns for f in by_tick.values() if f.fresh[3])
    assert device_times[-1] > (1 << 32) * 1_000_000  # unwrapped past the u32 ms counter
    assert np.all(np.diff(device_times) > 0)

    assert sum(h.crc_errors for h in health) == len(corrupt)
    for h in health:
        assert h.crc_errors == sum(1 for k, _ in corrupt if k == h.imu)
        assert h.gaps == sum(1 for k, _ in missing if k == h.imu)
        assert h.frames == n_ticks - h.gaps
        assert h.port == ptys[imus.index(h.imu)].path
    assert source.frames_dropped == 0


@dataclass
class _Interrupted:
    """A 16-port stream that ``interrupt`` held up part-way (``_stream_with_an_interruption``)."""

    sync: object
    frames: list
    ticks: list[set[int]]
    """Per frame, the ticks its fresh samples came from."""
    written_late: int
    """Ticks the device itself wrote later than a frame waits, or could not send (a full port)."""
    frames_before: int
    late_before: int
    interrupt_result: object


def _stream_with_an_interruption(bases: dict[int, int], n_ticks: int, frames_first: int, interrupt, held=None) -> _Interrupted:
    """``n_ticks`` of all 16 IMUs from a device process into a ``SerialGloveSource`` (latency 150 ms);
    once more than ``frames_first`` frames are out, ``interrupt(source)`` runs, then the stream ends.
    ``held`` as in ``TickWriter``."""
    imus = list(range(NUM_IMUS))
    ptys = [PtyPair() for _ in range(NUM_IMUS)]
    try:
        source = SerialGloveSource(glove_config([p.path for p in ptys], imus, latency_ms=150.0))
        assert wait_for(lambda: all(h.connected for h in source.health()))
        writer = TickWriter(ptys, imus, bases, n_ticks, held=held)
        frames = []
        consumer = threading.Thread(target=lambda: frames.extend(source.frames()), daemon=True)
        consumer.start()
        writer.start()
        assert wait_for(lambda: len(frames) > frames_first, 20.0)
        late_before, frames_before = source.sync.late_dropped, len(frames)
        result = interrupt(source)
        written = writer.join()
        time.sleep(0.5)
        source.close()
        consumer.join(10)
    finally:
        source.close()
        for p in ptys:
            p.close()
    sync = source.sync
    ticks = [{(f.samples[k].device_time_ns // 1_000_000 - bases[k]) // PERIOD_MS for k in np.flatnonzero(f.fresh)}
             for f in frames]  # fmt: skip
    return _Interrupted(sync, frames, ticks, ticks_written_late(written, sync.wait_ns), frames_before, late_before, result)


def test_a_held_up_reader_delivers_its_backlog_as_complete_frames():
    """The reader thread is held up for 1.5 s (here: its lock held, as a long GIL hold or a starved
    thread would): the 150 ticks that wait in the 16 ports come out as complete frames at their own
    times, not as frames closed after the first chunk of a few ports with the rest dropped late."""
    n_ticks = 400

    def hold(source: SerialGloveSource) -> None:
        with source.reader._lock:
            time.sleep(1.5)

    # A reader that starts after the writer (a busy machine) finds a backlog before the clock
    # offset is known, and loses it late; that start-up is not what this test holds up.
    run = _stream_with_an_interruption({k: 1000 + 3 * k for k in range(NUM_IMUS)}, n_ticks, 100, hold)
    sync, ticks, written_late = run.sync, run.ticks, run.written_late
    complete = [t for t, f in zip(ticks, run.frames) if len(t) == 1 and f.fresh.all()]
    held_from = max(max(t) for t in ticks[: run.frames_before] if t)  # the last tick out before the hold
    # The device side can be held up too on a busy machine: ticks it wrote later than any frame
    # waits (slop + latency) may be late however the reader behaves, and a tick that found a port's
    # buffer full was never sent; none is lost to the reader's hold.
    after = [t for t in complete if min(t) > held_from]
    missing = sorted(set(range(held_from + 1, n_ticks)) - {min(t) for t in after})
    assert len(after) >= n_ticks - 1 - held_from - 10 - written_late, (len(after), held_from, written_late, missing, sync.counters())
    assert sync.late_dropped - run.late_before <= NUM_IMUS * (2 + written_late), (run.late_before, written_late, missing, sync.counters())
    times = [f.frame_time_ns for f in run.frames]
    assert all(b > a for a, b in zip(times, times[1:]))


@pytest.mark.parametrize("stop_s", [0.3, 1.2])
def test_a_stopped_process_loses_nothing_that_waited_in_the_ports(stop_s):
    """The whole process is stopped (SIGSTOP, as a busy machine deschedules it) while the device
    keeps writing, for less and for far more than the synchronizer's 200-ms stale limit: the
    reader's wait returns empty past its timeout, the ports are full, and the backlog must still
    come out as complete frames, not as gaps with its samples late, and no IMU may be shut out
    of the frames after it (the ports' backlogs are read one after another)."""
    n_ticks = 300

    def stop(source: SerialGloveSource) -> float:
        # The helper reports how long the stop really lasted: on a busy machine its own sleep runs over.
        stopper = subprocess.Popen([sys.executable, "-c", "import os, signal, time; t = time.monotonic(); "
                                    f"os.kill({os.getpid()}, signal.SIGSTOP); time.sleep({stop_s}); os.kill({os.getpid()}, signal.SIGCONT); "
                                    "print(time.monotonic() - t)"], stdout=subprocess.PIPE, text=True)  # fmt: skip
        return float(stopper.communicate(timeout=30)[0])

    run = _stream_with_an_interruption({k: 5000 + 7 * k for k in range(NUM_IMUS)}, n_ticks, 80, stop)
    sync, written_late, stopped_s = run.sync, run.written_late, run.interrupt_result
    complete = {min(t) for t, f in zip(run.ticks, run.frames) if len(t) == 1 and f.fresh.all()}
    missing = sorted(set(range(WARMUP_TICKS, n_ticks)) - complete)
    if stopped_s > stop_s + 1.5:
        # A stop stretched past the stream's end by a busy machine is not the case this test covers.
        pytest.skip(f"the process was stopped for {stopped_s:.2f} s, not {stop_s} s (a busy machine)")
    assert len(missing) <= 2 + written_late, (missing, written_late, stopped_s, sync.counters())
    assert sync.late_dropped - run.late_before <= NUM_IMUS * (1 + written_late), (missing, written_late, stopped_s, sync.counters())


def test_ports_that_deliver_a_backlog_late_are_not_shut_out_of_the_frames_after_it():
    """Fifteen ports deliver nothing for 400 ms (longer than the 200-ms stale limit) while IMU 0's
    port, written first every tick, streams on; then they deliver their backlog at once. The
    backlog came after its frames' deadlines and is late, but from the next ticks on every frame
    is complete again: the late samples show where the fifteen streams are, so the frames wait for
    them again instead of closing on IMU 0 alone forever."""
    n_ticks, start, end = 300, 100, 140
    run = _stream_with_an_interruption({k: 3000 + 11 * k for k in range(NUM_IMUS)}, n_ticks, 30, lambda source: None,
                                       held=(range(1, NUM_IMUS), start, end))  # fmt: skip
    complete = {min(t) for t, f in zip(run.ticks, run.frames) if len(t) == 1 and f.fresh.all()}
    missing = sorted(set(range(end + 3, n_ticks)) - complete)
    assert len(missing) <= 2 + run.written_late, (missing, run.written_late, run.sync.counters())
    assert run.sync.late_dropped <= (NUM_IMUS - 1) * (end - start + 1) + NUM_IMUS * (1 + run.written_late), run.sync.counters()


def test_reader_recovers_when_a_pty_is_closed_and_reopened(tmp_path):
    link = str(tmp_path / "ttyIMU5")
    pty = PtyPair()
    point_link(link, pty.path)
    got: list[ImuSample] = []
    reader = SerialGloveReader(glove_config([link], [5]), got.append, backoff_s=(0.02, 0.1))
    state = {"pty": pty, "run": True}

    def write_forever():
        n = 0
        while state["run"]:
            try:
                state["pty"].write(encode_imusol(1, n * PERIOD_MS, quat_for(5, n)))
            except OSError:
                pass
            n += 1
            time.sleep(PERIOD_MS / 1000)

    writer = threading.Thread(target=write_forever, daemon=True)
    with reader:
        writer.start()
        assert wait_for(lambda: len(got) >= 10)
        before = reader.health()[5]
        assert before.connected and before.reconnects == 0 and before.last_error == ""

        old = state["pty"]
        state["pty"] = PtyPair()  # the device comes back under a new node, not yet linked
        # Unplugged, its node goes (as udev removes it): the old pts number is free for any other
        # process's new pty at once (another test worker's), so the link must not keep naming it.
        os.unlink(link)
        old.close()
        assert wait_for(lambda: not reader.health()[5].connected)
        down = reader.health()[5]
        assert down.last_error and link in down.last_error
        time.sleep(0.2)
        assert not reader.health()[5].connected  # still gone: reopen attempts fail

        point_link(link, state["pty"].path)
        count = len(got)
        assert wait_for(lambda: reader.health()[5].connected and len(got) > count + 10)
        up = reader.health()[5]
        assert up.reconnects >= 1
        assert up.rate_hz > 0
        state["run"] = False
    writer.join()
    state["pty"].close()
    assert all(s.imu == 5 for s in got)
    assert [s.seq for s in got] == list(range(len(got)))


class FrameServer:
    """A TCP server that streams IMUSOL frames to each client until stopped."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.create_server(("127.0.0.1", port))
        self.port = self.sock.getsockname()[1]
        self.stop_flag = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.sock.settimeout(0.05)
        n = 0
        while not self.stop_flag.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            with conn:
                while not self.stop_flag.is_set():
                    try:
                        conn.sendall(encode_imusol(0, n * PERIOD_MS, quat_for(2, n)))
                    except OSError:
                        break
                    n += 1
                    time.sleep(PERIOD_MS / 1000)

    def close(self) -> None:
        self.stop_flag.set()
        self.thread.join()
        self.sock.close()


def test_reader_recovers_when_a_tcp_device_restarts():
    server = FrameServer()
    port = server.port
    got: list[ImuSample] = []
    reader = SerialGloveReader(glove_config([f"socket://127.0.0.1:{port}"], [2]), got.append, backoff_s=(0.02, 0.1))
    with reader:
        assert wait_for(lambda: len(got) >= 10)
        server.close()
        assert wait_for(lambda: not reader.health()[2].connected)
        assert "socket" in reader.health()[2].last_error or "127.0.0.1" in reader.health()[2].last_error
        time.sleep(0.15)
        server = FrameServer(port)
        count = len(got)
        assert wait_for(lambda: len(got) > count + 10)
        assert reader.health()[2].reconnects >= 1 and reader.health()[2].connected
    server.close()


def test_invalid_records_are_counted_and_skipped_and_gaps_detected():
    pty = PtyPair()
    got: list[ImuSample] = []
    try:
        with SerialGloveReader(glove_config([pty.path], [9]), got.append) as reader:
            assert wait_for(lambda: reader.health()[9].connected)
            data = b"".join(
                [
                    encode_imusol(9, 100, (1, 0, 0, 0)),
                    b"\x00garbage\x5a",
                    encode_imusol(9, 110, (float("nan"), 0, 0, 0), euler=(0, 0, 0)),
                    encode_imusol(9, 140, (1, 0, 0, 0)),  # 120 and 130 never came
                ]
            )
            pty.write(data)
            assert wait_for(lambda: reader.health()[9].frames == 2)
            h = reader.health()[9]
            assert reader.invalid_records() == {9: 1}
            assert h.bytes_skipped == 9 and h.crc_errors == 0
            assert h.gaps == 2  # 110 was received (if unusable); 120 and 130 are missing
            assert [s.device_time_ns for s in got] == [100_000_000, 140_000_000]
    finally:
        pty.close()


def test_stop_is_idempotent_and_unreachable_port_is_reported():
    reader = SerialGloveReader(glove_config(["/dev/does-not-exist-fsglove"], [0]), backoff_s=(0.02, 0.05))
    reader.start()
    assert wait_for(lambda: reader.health()[0].last_error != "")
    h = reader.health()
    assert not h[0].connected and "/dev/does-not-exist-fsglove" in h[0].last_error
    assert all(not x.connected and x.port == "" for x in h[1:])
    reader.stop()
    reader.stop()
    assert not reader.running


def _descriptor_is_open(fd: int) -> bool:
    try:
        os.fstat(fd)
        return True
    except OSError:
        return False


def test_stops_from_several_threads_close_each_descriptor_once():
    # A second close of a number the process has since reused would close someone else's file.
    for _ in range(20):
        reader = SerialGloveReader(glove_config(["/dev/does-not-exist-fsglove"], [0]), backoff_s=(0.02, 0.05))
        reader.start()
        errors: list[BaseException] = []

        def stop() -> None:
            try:
                reader.stop()
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=stop) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=10)
        reused = [os.pipe() for _ in range(4)]
        assert not errors and not reader.running
        assert all(_descriptor_is_open(fd) for pair in reused for fd in pair)
        for pair in reused:
            for fd in pair:
                os.close(fd)


def test_serial_source_from_spec_names_the_problem(tmp_path):
    with pytest.raises(ValueError, match="needs a config"):
        SerialGloveSource.from_spec("")
    with pytest.raises(ValueError, match=str(tmp_path / "nope.toml")):
        SerialGloveSource.from_spec(str(tmp_path / "nope.toml"))
    src = SerialGloveSource.from_spec("right")
    try:
        assert [p.imu for p in src.config.ports][:3] == [12, 7, 0]
        assert len(src.health()) == NUM_IMUS
    finally:
        src.close()
    assert list(src.frames()) == []
    assert os.path.basename(src.config.source) == "right.toml"
