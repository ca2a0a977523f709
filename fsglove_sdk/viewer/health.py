"""Per-IMU health rows for the viewer's health panel (the same figures as ``fsglove monitor``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import ImuHealth
from fsglove_sdk.hand.model_data import JOINT_NAMES
from fsglove_sdk.stream_stats import StreamStats

STALE_WARN_PERCENT = 5.0
"""An IMU stale in more frames than this is flagged."""


@dataclass(frozen=True)
class ImuHealthRow:
    """One IMU's line in the health panel.

    Attributes:
        imu: IMU index (= MANO link).
        link: MANO link name.
        rate_hz: Sample rate, Hz.
        crc_errors: Frames dropped for a bad CRC.
        stale_percent: Share of glove frames without a fresh sample, %.
        connected: Port open.
        problem: What is wrong ("" when healthy): "link down…" or "stale"; CRC errors show in their own column.
    """

    imu: int
    link: str
    rate_hz: float
    crc_errors: int
    stale_percent: float
    connected: bool
    problem: str


def health_rows(health: Sequence[ImuHealth], stats: StreamStats) -> list[ImuHealthRow]:
    """Rows in IMU order from the source's ``health()`` and the stream's statistics."""
    stale = stats.stale_percent()
    rows = []
    for h in sorted(health, key=lambda h: h.imu):
        stale_pct = float(stale[h.imu]) if 0 <= h.imu < len(stale) else float("nan")
        if not h.connected:
            problem = f"link down{': ' + h.last_error if h.last_error else ''}"
        elif stale_pct > STALE_WARN_PERCENT:
            problem = "stale"
        else:
            problem = ""
        link = JOINT_NAMES[h.imu] if 0 <= h.imu < len(JOINT_NAMES) else "?"
        rows.append(ImuHealthRow(h.imu, link, float(h.rate_hz), int(h.crc_errors), stale_pct, bool(h.connected), problem))
    return rows


def health_markdown(rows: Sequence[ImuHealthRow], frame_rate_hz: float) -> str:
    """A markdown table of ``rows`` with the glove frame rate in the heading."""
    lines = [
        f"**Glove** {frame_rate_hz:.1f} Hz",
        "",
        "| IMU | link | Hz | CRC | stale % | status |",
        "|---:|:---|---:|---:|---:|:---|",
    ]
    for r in rows:
        status = "ok" if not r.problem else f"**{r.problem}**"
        stale = "–" if np.isnan(r.stale_percent) else f"{r.stale_percent:.1f}"
        lines.append(f"| {r.imu} | {r.link} | {r.rate_hz:.0f} | {r.crc_errors} | {stale} | {status} |")
    return "\n".join(lines)
