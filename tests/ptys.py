"""Pseudo-terminal pairs standing in for serial ports in tests and benchmarks.

The reader opens the slave side by path (``PtyPair.path``, or a stable symlink
that can be re-pointed to emulate a device coming back); the test writes device
bytes to, and reads host bytes from, the master side.
"""

from __future__ import annotations

import os
import select
import tty


class PtyPair:
    """One pty: ``path`` is the serial-port side, ``write``/``read`` act on the device side."""

    def __init__(self) -> None:
        self.master_fd, self._slave_fd = os.openpty()
        # Raw from the start: bytes written before the reader opens the port must not be echoed.
        tty.setraw(self._slave_fd)
        self.path = os.ttyname(self._slave_fd)

    def write(self, data: bytes) -> None:
        """Send ``data`` as the device would (blocks while the port's input buffer is full)."""
        view = memoryview(data)
        while view:
            view = view[os.write(self.master_fd, view) :]

    def read(self, timeout_s: float) -> bytes:
        """Bytes the host wrote to the port within ``timeout_s`` (b'' if none)."""
        ready, _, _ = select.select([self.master_fd], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self.master_fd, 4096)
        except OSError:
            return b""

    def drain(self) -> None:
        """Discard what the host wrote so far."""
        while self.read(0.0):
            pass

    def close(self) -> None:
        """Close both sides: a reader of ``path`` sees the device disappear. Idempotent."""
        for fd in (self.master_fd, self._slave_fd):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master_fd = self._slave_fd = -1

    def __enter__(self) -> "PtyPair":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def point_link(link: str, target: str) -> None:
    """Atomically make symlink ``link`` point at ``target`` (a re-enumerated device node)."""
    tmp = f"{link}.tmp"
    if os.path.lexists(tmp):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, link)
