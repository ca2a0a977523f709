"""The simulated glove's device side: a process of its own that writes frames to the ptys at real time.

A real glove's timing does not depend on the PC that reads it; so the simulator's
writer must not share a process (or a GIL) with what consumes it. The parent
(``SimulatedGlove``) computes the frames and streams them to this process's stdin;
this process writes each tick's frames to the pty masters it inherited, on a
fixed schedule, and reports every tick on stdout. Standard library only, so it
starts in a few tens of milliseconds.

Wire format (little-endian):

* stdin, per chunk: ``u32 n_ticks`` (0 = end of run), then per tick ``n_ports × u16``
  frame lengths (0 = nothing written, a lost frame), then the frames' bytes back to back.
* stdout, per tick written: ``u32 tick index, i64 host time (ns, CLOCK_MONOTONIC), u32 overflow mask``
  (bit ``p``: port ``p`` still held unsent bytes, so its frame was not written).

Usage: ``python -m fsglove_sdk.sim.pty_writer PERIOD_NS FD [FD ...]``.
"""

from __future__ import annotations

import os
import queue
import signal
import struct
import subprocess
import sys
import threading
import time

REPORT = struct.Struct("<IqI")
"""One written tick on stdout."""

_COUNT = struct.Struct("<I")
_AHEAD_CHUNKS = 3
"""Chunks read ahead of the writer; past that, stdin back-pressures the parent."""


def encode_chunk(ticks: "list[list[bytes]]") -> bytes:
    """Ticks (per tick, one frame per port; ``b""`` for none) in the stdin format; ``[]`` ends the run."""
    if not ticks:
        return _COUNT.pack(0)
    lengths = struct.Struct(f"<{len(ticks[0])}H")
    parts = [_COUNT.pack(len(ticks))]
    parts += [lengths.pack(*map(len, frames)) for frames in ticks]
    parts += [frame for frames in ticks for frame in frames]
    return b"".join(parts)


def start_writer(fds: "list[int]", period_ns: int) -> subprocess.Popen:
    """This module as a process writing to the pty masters ``fds`` every ``period_ns`` (stdin/stdout piped)."""
    return subprocess.Popen([sys.executable, "-m", "fsglove_sdk.sim.pty_writer", str(period_ns), *map(str, fds)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=fds)  # fmt: skip


def read_chunks(stream, n_ports: int, out: "queue.Queue[list[list[bytes]] | None]") -> None:
    """Parse chunks from ``stream`` into ``out`` (``None`` at the end of the run or of the stream)."""
    lengths = struct.Struct(f"<{n_ports}H")
    try:
        while True:
            head = stream.read(_COUNT.size)
            if len(head) < _COUNT.size:
                break
            (n,) = _COUNT.unpack(head)
            if n == 0:
                break
            sizes = [lengths.unpack(stream.read(lengths.size)) for _ in range(n)]
            body = stream.read(sum(sum(s) for s in sizes))
            ticks, at = [], 0
            for s in sizes:
                frames = []
                for size in s:
                    frames.append(body[at : at + size])
                    at += size
                ticks.append(frames)
            out.put(ticks)
    finally:
        out.put(None)


class _Port:
    """A non-blocking pty master with the bytes the kernel has not taken yet."""

    __slots__ = ("fd", "pending")

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.pending = b""
        os.set_blocking(fd, False)

    def flush(self) -> None:
        while self.pending:
            try:
                n = os.write(self.fd, self.pending)
            except BlockingIOError:
                return
            except OSError:
                self.pending = b""  # the pty is gone (the parent closed it): nothing to deliver
                return
            self.pending = self.pending[n:]

    def write(self, frame: bytes) -> bool:
        """Write ``frame`` whole; False (nothing written) while earlier bytes are still unsent."""
        self.flush()
        if self.pending:
            return False
        self.pending = frame
        self.flush()
        return True


def run(period_ns: int, fds: list[int], stdin, stdout) -> int:
    """Write ticks from ``stdin`` to ``fds`` every ``period_ns`` from the first chunk's arrival."""
    ports = [_Port(fd) for fd in fds]
    chunks: queue.Queue = queue.Queue(maxsize=_AHEAD_CHUNKS)
    threading.Thread(target=read_chunks, args=(stdin, len(ports), chunks), daemon=True).start()
    chunk = chunks.get()
    t0 = time.monotonic_ns()
    k = 0
    while chunk is not None:
        for frames in chunk:
            wait_ns = t0 + k * period_ns - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(wait_ns / 1e9)
            host_ns = time.monotonic_ns()
            overflow = 0
            for p, (port, frame) in enumerate(zip(ports, frames)):
                if frame and not port.write(frame):
                    overflow |= 1 << p
            try:
                stdout.write(REPORT.pack(k, host_ns, overflow))
                stdout.flush()
            except BrokenPipeError:
                return 0  # the parent is gone
            k += 1
        chunk = chunks.get()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        print("usage: python -m fsglove_sdk.sim.pty_writer PERIOD_NS FD [FD ...]", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops this process
    return run(int(args[0]), [int(a) for a in args[1:]], sys.stdin.buffer, sys.stdout.buffer)


if __name__ == "__main__":
    sys.exit(main())
