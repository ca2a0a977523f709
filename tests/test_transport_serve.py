"""``fsglove serve`` end to end: simulator on ptys → serial driver → gRPC → client source."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np

from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuHealth
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.transport.client_source import DEFAULT_WINDOW, GrpcGloveSource
from fsglove_sdk.transport.server import GloveServer


def test_serve_path_imports_no_torch_or_scipy():
    code = (
        "import sys\n"
        "import fsglove_sdk.transport.server, fsglove_sdk.transport.client_source, fsglove_sdk.transport.v0_source\n"
        "import fsglove_sdk.driver.source, fsglove_sdk.cli.serve_cmd\n"
        "from fsglove_sdk.cli.main import build_parser\n"
        "build_parser().parse_args(['serve', '--config', 'x.toml'])\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'scipy'))\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(port: int) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--source", "sim", "--bind", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line = proc.stdout.readline()
    assert f"127.0.0.1:{port}" in line, line + proc.stderr.read() if proc.poll() is not None else line
    return proc


def _take(src: Source, n: int, timeout_s: float = 10.0) -> list[GloveFrame]:
    out: list[GloveFrame] = []
    end = time.monotonic() + timeout_s
    for frame in src.frames():
        out.append(frame)
        if len(out) >= n or time.monotonic() > end:
            break
    return out


def test_killed_server_restarts_client_reconnects_and_sigterm_exits_zero():
    port = _free_port()
    first = _serve(port)
    src = GrpcGloveSource(f"127.0.0.1:{port}", reconnect_min_s=0.05, reconnect_max_s=0.25)
    second = None
    try:
        before = _take(src, 50)
        assert len(before) == 50
        first.kill()
        first.wait(5)
        second = _serve(port)
        after = _take(src, 50)
        assert len(after) == 50
        gaps = [g for g in src.gaps if g.reason == "server_restart"]
        # The gap starts after the last frame received: the last one taken, or one of the few
        # (at most the flow-control window) already queued behind it.
        assert len(gaps) == 1 and 0 <= gaps[0].after_seq - before[-1].seq <= DEFAULT_WINDOW and gaps[0].missing > 0
        assert src.counters.reconnects >= 1
        t0 = time.monotonic()
        second.send_signal(signal.SIGTERM)
        assert second.wait(5) == 0
        assert time.monotonic() - t0 < 2.0
    finally:
        src.close()
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(5)


class RecordingSource(Source):
    """Passes another source's frames through and keeps them, to compare with what a client got."""

    def __init__(self, inner: Source) -> None:
        self.inner = inner
        self.seen: dict[int, GloveFrame] = {}

    def frames(self) -> Iterator[GloveFrame]:
        for f in self.inner.frames():
            self.seen[f.seq] = f
            yield f

    def health(self) -> list[ImuHealth]:
        return self.inner.health()

    def close(self) -> None:
        self.inner.close()


def test_two_simulated_gloves_at_100hz_delivered_in_order_and_identical():
    from fsglove_sdk.sim.source import SimulatedGloveSource

    duration = 5.0
    servers, clients, results = [], [], {}
    try:
        for hand, seed in ((HandSide.RIGHT, 1), (HandSide.LEFT, 2)):
            rec = RecordingSource(SimulatedGloveSource(hand=hand, seed=seed, rate_hz=100))
            servers.append((GloveServer(rec, "127.0.0.1:0").start(), rec))
        for srv, _ in servers:
            clients.append(GrpcGloveSource(f"127.0.0.1:{srv.port}"))

        def run(i: int, src: GrpcGloveSource) -> None:
            frames, end = [], None
            for f in src.frames():
                end = end or time.monotonic() + duration
                frames.append(f)
                if time.monotonic() >= end:
                    break
            results[i] = frames

        threads = [threading.Thread(target=run, args=(i, c)) for i, c in enumerate(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(duration + 20)
    finally:
        for c in clients:
            c.close()
        for srv, _ in servers:
            srv.stop()
    for i, hand in enumerate((HandSide.RIGHT, HandSide.LEFT)):
        frames = results[i]
        seqs = np.array([f.seq for f in frames])
        assert np.all(np.diff(seqs) > 0), "frames out of order"
        span = seqs[-1] - seqs[0] + 1
        # Flow control drops what a client did not take in time; every dropped frame is a reported gap.
        missing = sum(g.missing for g in clients[i].gaps if g.after_seq >= seqs[0] and g.next_seq <= seqs[-1])
        assert len(frames) + missing == span, f"glove {i}: {len(frames)} delivered + {missing} reported != {span}"
        # 100 Hz on the glove's own clock: one grid slot per 10 ms of frame time. How far the newest
        # frame lags the wall clock is up to the machine's load (a held-up reader delivers its
        # backlog in full), so the span only has to show that the stream kept going.
        elapsed_s = (frames[-1].frame_time_ns - frames[0].frame_time_ns) / 1e9
        assert abs(span - 1 - 100 * elapsed_s) <= 2, (span, elapsed_s)
        assert span >= 0.5 * 100 * duration
        rec = servers[i][1].seen
        for f in frames[::25]:
            ref = rec[f.seq]
            assert f.hand is hand and f.glove_id == ref.glove_id
            np.testing.assert_array_equal(f.fresh, ref.fresh)
            np.testing.assert_allclose(f.quaternions(), ref.quaternions(), atol=1e-6)
            assert [s.device_time_ns for s in f.samples if s] == [s.device_time_ns for s in ref.samples if s]
