"""The fsglove.v1 server and client source over real gRPC on loopback."""

from __future__ import annotations

import math
import shutil
import subprocess
import threading
import time
from concurrent import futures

import grpc
import numpy as np
import pytest

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2_grpc as pb_grpc
from fsglove_sdk.transport.client import GloveClient, make_channel
from fsglove_sdk.transport.client_source import DEFAULT_WINDOW, GrpcGloveSource, TransportError
from fsglove_sdk.transport.convert import frame_to_message
from fsglove_sdk.transport.server import GloveServer
from transport_fixtures import TickingSource, expected_quat, make_frame


def _collect(source, duration_s: float, limit: int | None = None) -> list:
    out = []
    end = time.monotonic() + duration_s
    for frame in source.frames():
        out.append(frame)
        if time.monotonic() >= end or (limit is not None and len(out) >= limit):
            break
    return out


@pytest.fixture
def server():
    srv = GloveServer(TickingSource(glove_id="g-left", hand=HandSide.LEFT), "127.0.0.1:0").start()
    yield srv
    srv.stop()


def test_stream_delivers_every_frame_in_order_with_content(server):
    with GrpcGloveSource(f"127.0.0.1:{server.port}") as src:
        frames = _collect(src, 60.0, limit=150)  # a count, not a time: a busy host may be slow to deliver
    seqs = [f.seq for f in frames]
    span = seqs[-1] - seqs[0] + 1
    assert len(frames) == 150
    # In order; a frame the consumer was too slow to take (flow control) is a reported gap.
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    assert len(frames) + sum(g.missing for g in src.gaps) == span
    for f in frames[::17]:
        assert f.glove_id == "g-left" and f.hand is HandSide.LEFT
        for k in (0, 9, 15):
            np.testing.assert_allclose(f.samples[k].quat, expected_quat(f.seq, k), atol=1e-6)
        assert not f.fresh[15] and f.fresh[:15].all()
    assert src.counters.rejected == 0 and all(g.reason == "sequence" for g in src.gaps)
    # Host times on the local clock: frames arrive after their time, never before. A wrong clock
    # mapping is off by the clocks' difference; a busy host delays delivery by tens of ms.
    lat = src.frame_latency.summary()
    assert 0.0 <= lat["p50_ms"] < 250.0


def test_info_health_start_stop_and_setup(server):
    client = GloveClient(make_channel(f"127.0.0.1:{server.port}"))
    time.sleep(0.1)
    info = client.info()
    assert info.glove_id == "g-left" and info.hand is HandSide.LEFT and info.session_id == server.session_id
    health = client.health()
    assert [h.imu for h in health] == list(range(16)) and health[3].port == "tick3" and health[3].rate_hz == 100.0
    assert client.stop() is False and client.info().streaming is False
    published = server.frames_published
    time.sleep(0.2)
    assert server.frames_published == published
    assert client.start() is True
    time.sleep(0.2)
    assert server.frames_published > published
    with pytest.raises(grpc.RpcError) as err:
        client.imu_setup(imus=[3, 16])
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "IMU index 16" in err.value.details()
    with pytest.raises(grpc.RpcError) as err:
        client.imu_setup(mode="12axis")
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as err:
        client.imu_setup(imus=[3], rate_hz=200)
    assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION and "serial glove" in err.value.details()
    client.channel.close()


def test_slow_client_loses_frames_without_slowing_another(server):
    server._queue_frames = 20  # noqa: SLF001 - small queue so the slow client overflows quickly
    # A small, fixed HTTP/2 receive window, as on a congested link: the slow reader's
    # backlog then piles up in the server's queue for it instead of in the client's buffer.
    channel = grpc.insecure_channel(
        f"127.0.0.1:{server.port}", options=[("grpc.http2.bdp_probe", 0), ("grpc.http2.lookahead_bytes", 16384)]
    )
    call = GloveClient(channel).stream(max_batch=1)
    reported = []
    slow = threading.Event()
    slow.set()

    def read_slowly():
        try:
            for batch in call:
                reported.append(batch.dropped_frames)
                if slow.is_set():
                    time.sleep(0.1)
        except grpc.RpcError:
            pass  # cancelled at the end of the test

    t = threading.Thread(target=read_slowly, daemon=True)
    t.start()
    with GrpcGloveSource(f"127.0.0.1:{server.port}") as fast:
        _collect(fast, 0.5)  # a consumer that stops reading loses frames (flow control): keep reading
        start_rate = time.monotonic()
        frames = _collect(fast, 2.5)
        elapsed = time.monotonic() - start_rate
    # The batches the slow reader got so far may have waited in the transport since before the
    # first drop (seen beside two busy processes): it now drains its backlog until the count reaches it.
    slow.clear()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not (reported and reported[-1] > 50):
        time.sleep(0.05)
    call.cancel()
    t.join(2)
    seqs = [f.seq for f in frames]
    # The fast client is never held back by the slow one: the server kept producing at 100 Hz for
    # it, and whatever it did not take in time (its own pace on a busy machine) is a reported gap.
    span = seqs[-1] - seqs[0] + 1
    assert span / elapsed > 95.0
    assert len(frames) + sum(g.missing for g in fast.gaps if g.after_seq >= seqs[0]) == span
    assert reported and reported[-1] > 50  # drops counted and reported in the slow client's stream


def test_wrong_or_missing_token_is_refused():
    srv = GloveServer(TickingSource(), "127.0.0.1:0", token="s3cret").start()
    try:
        for token in ("wrong", None):
            src = GrpcGloveSource(f"127.0.0.1:{srv.port}", token=token)
            with pytest.raises(TransportError, match="UNAUTHENTICATED"):
                _collect(src, 3.0, limit=1)
            src.close()
        with GrpcGloveSource.from_spec(f"//127.0.0.1:{srv.port}?token=s3cret") as ok:
            assert len(_collect(ok, 3.0, limit=5)) == 5
    finally:
        srv.stop()


def test_clock_offset_within_1ms_of_injected_offset_under_jitter():
    offset = 41_000_000_000  # server clock runs 41 s ahead of ours
    rng = np.random.default_rng(11)
    lock = threading.Lock()

    def jittery_clock():
        t = time.monotonic_ns() + offset
        with lock:
            delay = rng.uniform(0.0, 0.004)
        time.sleep(delay)  # after reading: the reply leaves late, an asymmetric delay
        return t

    source = TickingSource(clock=lambda: time.monotonic_ns() + offset)
    srv = GloveServer(source, "127.0.0.1:0", clock=jittery_clock).start()
    try:
        with GrpcGloveSource(f"127.0.0.1:{srv.port}", clock_interval_s=0.03) as src:
            frames = _collect(src, 2.0)
            est = src.clock.offset_at(time.monotonic_ns())
            assert src.clock.samples >= 40
    finally:
        srv.stop()
    assert abs(est - (-offset)) < 1_000_000
    last = frames[-1]
    # frames come out on the local clock and carry the device -> local offset
    assert abs(last.frame_time_ns - time.monotonic_ns()) < 500_000_000
    assert abs(last.clock_offset_ns - (123_000 - offset)) < 1_000_000


def test_a_jump_of_the_clock_estimate_never_sends_frame_times_back():
    """Exchanges delayed on a busy host move the offset estimate back by 30 ms at once: the frames
    the client hands on keep strictly increasing times, and their offset follows the estimate."""
    srv = GloveServer(TickingSource(), "127.0.0.1:0").start()
    try:
        with GrpcGloveSource(f"127.0.0.1:{srv.port}") as src:
            frames = _collect(src, 1.0)
            before = src.clock.offset_at(time.monotonic_ns())
            # Low-delay exchanges 30 ms off outweigh every real one in the estimator's fit.
            for _ in range(200):
                t = time.monotonic_ns()
                src.clock.add(t, t + 30_000_000, t + 30_000_000, t + 1)
            assert before - src.clock.offset_at(time.monotonic_ns()) > 25_000_000
            frames += _collect(src, 4.0)  # 30 ms at 2 % needs 1.5 s of stream; a busy host may stall some of it
    finally:
        srv.stop()
    times = [f.frame_time_ns for f in frames]
    assert len(times) > 100 and all(b > a for a, b in zip(times, times[1:])), "frame times must increase strictly"
    assert before - src.shift.applied_ns > 25_000_000


def test_server_restart_is_reconnected_and_reported_as_a_gap():
    srv = GloveServer(TickingSource(), "127.0.0.1:0").start()
    port = srv.port
    src = GrpcGloveSource(f"127.0.0.1:{port}", reconnect_min_s=0.05, reconnect_max_s=0.2)
    try:
        before = _collect(src, 0.5)
        srv.stop()
        time.sleep(0.4)
        srv = GloveServer(TickingSource(), f"127.0.0.1:{port}").start()
        after = _collect(src, 1.0)
    finally:
        src.close()
        srv.stop()
    assert before and after
    assert src.counters.reconnects >= 1
    restarts = [g for g in src.gaps if g.reason == "server_restart"]
    assert len(restarts) == 1
    gap = restarts[0]
    # The last frame of the first session: a frame it sent after the first collection ended (a busy
    # machine) comes first in ``after``, before the new session's numbering starts again.
    frames = before + after
    restart_at = next(i for i in range(1, len(frames)) if frames[i].seq <= frames[i - 1].seq)
    assert restart_at >= len(before) and gap.after_seq == frames[restart_at - 1].seq
    # about 0.4 s down plus reconnection: tens of frames at 100 Hz
    assert 20 <= gap.missing <= 300
    assert gap.end_ns - gap.start_ns >= 0.35e9


class _RogueServicer(pb_grpc.GloveServiceServicer):
    """Speaks fsglove.v1 but sends some malformed frames."""

    def Info(self, request, context):
        return pb.InfoResponse(glove_id="rogue", hand=pb.HAND_RIGHT, rate_hz=100, session_id=5)

    def Clock(self, request, context):
        t = time.monotonic_ns()
        return pb.ClockResponse(client_send_ns=request.client_send_ns, server_receive_ns=t, server_transmit_ns=t)

    def Health(self, request, context):
        return pb.HealthResponse(imus=[pb.ImuHealth(imu=99)])

    def StreamFrames(self, request, context):
        t = time.monotonic_ns()
        good = [frame_to_message(make_frame(s, t)) for s in range(4)]
        bad_index = frame_to_message(make_frame(1, t))
        bad_index.imus[2].imu = 17
        bad_nan = frame_to_message(make_frame(2, t))
        bad_nan.imus[0].quat.x = math.nan
        bad_norm = frame_to_message(make_frame(3, t))
        bad_norm.imus[5].quat.w = 3.0
        bad_missing = frame_to_message(make_frame(3, t))
        bad_missing.imus[4].ClearField("quat")
        yield pb.FrameBatch(frames=[good[0], bad_index, good[1]], session_id=5)
        yield pb.FrameBatch(frames=[bad_nan, good[2], bad_norm, bad_missing, good[3]], session_id=5)
        while context.is_active():
            time.sleep(0.05)


def test_malformed_frames_are_rejected_counted_and_skipped():
    server = grpc.server(futures.ThreadPoolExecutor(4))
    pb_grpc.add_GloveServiceServicer_to_server(_RogueServicer(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        with GrpcGloveSource(f"127.0.0.1:{port}", clock_interval_s=0.05, health_interval_s=0.05) as src:
            frames = _collect(src, 2.0, limit=4)
            time.sleep(0.3)
            counters = src.counters
    finally:
        server.stop(0)
    assert [f.seq for f in frames] == [0, 1, 2, 3]
    assert counters.rejected == 4
    assert "IMU index 17" in counters.last_error or "health" in counters.last_error
    assert src.health()[0].connected is False  # the bad health reply was not taken


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make a certificate")
def test_tls_stream(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True,
    )
    srv = GloveServer(TickingSource(), "127.0.0.1:0", token="t", tls_cert=cert.read_bytes(), tls_key=key.read_bytes()).start()
    try:
        with GrpcGloveSource.from_spec(f"//localhost:{srv.port}?token=t&ca={cert}") as src:
            assert len(_collect(src, 3.0, limit=10)) == 10
        plain = GrpcGloveSource(f"127.0.0.1:{srv.port}", token="t", reconnect_max_s=0.1)
        time.sleep(0.5)
        assert plain.counters.frames == 0 and plain.counters.reconnects >= 1
        plain.close()
    finally:
        srv.stop()


def test_from_spec_errors_name_the_problem():
    with pytest.raises(ValueError, match="unknown option"):
        GrpcGloveSource.from_spec("//h:1?tokn=x")
    with pytest.raises(ValueError, match="expected //host:port"):
        GrpcGloveSource.from_spec("nohost")
    with pytest.raises(ValueError, match="ca file"):
        GrpcGloveSource.from_spec("//h:1?ca=/no/such.pem")


def test_a_consumer_at_half_rate_gets_fresh_frames_and_the_drops_as_gaps(server):
    """Flow control: at most ``window`` frames wait for a slow consumer, so its newest frame stays young.

    The consumer takes a frame every 20 ms from a 100 Hz glove. Whatever the machine's load,
    what it holds is bounded by the window (4 frames × 20 ms) plus delivery; the frames it
    could not take are dropped at the server and each one is reported as missing in a gap.
    """
    with GrpcGloveSource(f"127.0.0.1:{server.port}") as src:
        frames, ages = [], []
        end = time.monotonic() + 4.0
        for frame in src.frames():
            ages.append(time.monotonic_ns() - frame.frame_time_ns)
            frames.append(frame)
            time.sleep(0.02)
            if time.monotonic() > end:
                break
        counters = src.counters
    seqs = [f.seq for f in frames]
    span = seqs[-1] - seqs[0] + 1
    assert counters.server_dropped > 0 and counters.missing >= span - len(frames) > 0
    # Age bound from the contract: the window's frames, each held for one consumer period, plus
    # a generous allowance for delivery on a loaded machine — not seconds of backlog.
    window_s = DEFAULT_WINDOW * 0.02
    assert np.median(ages[50:]) / 1e9 < window_s + 0.1, np.median(ages[50:]) / 1e6
    assert max(ages[-20:]) / 1e9 < window_s + 0.5


def test_silent_server_ends_the_stream_with_a_named_idle_error():
    from fsglove_sdk.frame_queue import SourceIdleError

    srv = GloveServer(TickingSource(count=20), "127.0.0.1:0").start()
    try:
        src = GrpcGloveSource.from_spec(f"//127.0.0.1:{srv.port}?idle=0.5")
        got = []
        with pytest.raises(SourceIdleError, match=rf"grpc://127.0.0.1:{srv.port}: nothing received for 0.5 s"):
            for f in src.frames():
                got.append(f)
        # The frames published after the client subscribed, then silence.
        assert got and got[-1].seq == 19
        src.close()
    finally:
        srv.stop()


def test_unreachable_server_ends_with_an_idle_error_not_a_hang():
    from fsglove_sdk.frame_queue import SourceIdleError

    src = GrpcGloveSource("127.0.0.1:1", idle_timeout_s=0.5, reconnect_min_s=0.05)
    with pytest.raises(SourceIdleError):
        next(iter(src.frames()))
    assert src.counters.reconnects >= 1 and "UNAVAILABLE" in src.counters.last_error
    src.close()
