"""The per-IMU health table shared by ``fsglove monitor`` and ``fsglove demo``."""

from __future__ import annotations

import time

from rich.table import Table

from fsglove_sdk.datamodel import ImuHealth
from fsglove_sdk.stream_stats import StreamStats


def health_table(health: list[ImuHealth], stats: StreamStats, title: str = "IMU health") -> Table:
    """A rich table: one row per IMU with rate, counters and staleness."""
    now = time.monotonic_ns()
    table = Table(title=f"{title} — {stats.frames} frames, {stats.frame_rate_hz:.1f} Hz")
    for col in ("IMU", "port", "rate Hz", "samples", "CRC err", "skipped B", "gaps", "stale %", "last seen", "link"):
        table.add_column(col, justify="right" if col not in ("port", "link") else "left")
    stale = stats.stale_percent()
    for h in sorted(health, key=lambda h: h.imu):
        seen = f"{(now - h.last_seen_ns) / 1e6:.0f} ms ago" if h.last_seen_ns else "never"
        link = "[green]up[/green]" if h.connected else f"[red]down[/red] {h.last_error}"
        stale_txt = f"{stale[h.imu]:.2f}"
        if stale[h.imu] > 5:
            stale_txt = f"[yellow]{stale_txt}[/yellow]"
        table.add_row(
            str(h.imu), h.port, f"{h.rate_hz:.1f}", str(h.frames), str(h.crc_errors),
            str(h.bytes_skipped), str(h.gaps), stale_txt, seen, link,
        )
    return table
