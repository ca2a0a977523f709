"""Per-recording quality figures of a batch: stream health, calibration residuals, robot-side metrics.

One flat row per (recording, hand) so the table loads into any spreadsheet or dataframe, as CSV
(``table_csv``) or Parquet (``write_table_parquet``, with pyarrow); ``summary`` aggregates the
rows. Gaps are read from frame times: an interval longer than ``GAP_FACTOR`` × the median
interval is a gap of that interval less one period.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

GAP_FACTOR = 1.5
ROBOT_METRICS = ("tip_err_mm", "pinch_success", "false_close", "aperture_err_mm", "penetration_mm")
STREAM_COLUMNS = ("frames", "duration_s", "rate_hz", "gaps", "gap_s", "stale_share", "invalid_joint_share",
                  "damaged_records", "skipped_messages", "truncated")  # fmt: skip
CALIBRATION_COLUMNS = ("calib_heading_spread_deg", "calib_hold_residual_max_deg", "calib_hinge_residual_max_deg",
                       "calib_pinch_gap_max_mm", "calib_warnings")  # fmt: skip


def stream_qa(frame_times_ns: np.ndarray, stale: np.ndarray, joint_invalid: np.ndarray) -> dict[str, float]:
    """Stream figures of one hand.

    Args:
        frame_times_ns: ``(N,)`` glove frame times, ns, increasing.
        stale: ``(N, 16)`` bool, IMU had no fresh sample in the frame.
        joint_invalid: ``(N, 16)`` bool, joint rotation rested on a stale or missing IMU.

    Returns:
        ``frames``, ``duration_s``, ``rate_hz`` (from the median interval), ``gaps`` (count),
        ``gap_s`` (time lost in them), ``stale_share`` and ``invalid_joint_share`` (0..1 over
        frames × IMUs / joints).
    """
    t = np.asarray(frame_times_ns, dtype=np.int64)
    n = len(t)
    out = {"frames": n, "duration_s": 0.0, "rate_hz": float("nan"), "gaps": 0, "gap_s": 0.0,
           "stale_share": float(np.mean(stale)) if n else float("nan"),
           "invalid_joint_share": float(np.mean(joint_invalid)) if n else float("nan")}  # fmt: skip
    if n >= 2:
        dt = np.diff(t)
        period = float(np.median(dt))
        out["duration_s"] = float(t[-1] - t[0]) / 1e9
        if period > 0:
            out["rate_hz"] = 1e9 / period
            long = dt > GAP_FACTOR * period
            out["gaps"] = int(long.sum())
            out["gap_s"] = float((dt[long] - period).sum()) / 1e9
    return out


def _max_of(value: Any) -> float:
    """Largest finite number in a nested list/dict of numbers; NaN when there is none."""
    best = float("nan")
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, Mapping):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            best = v if math.isnan(best) else max(best, float(v))
    return best


def calibration_qa(residuals: Mapping[str, Any]) -> dict[str, float]:
    """Calibration figures from a profile's ``residuals`` (degrees, mm); NaN where the profile lacks them."""
    heading = residuals.get("heading_spread_deg")
    return {
        "calib_heading_spread_deg": float(heading) if isinstance(heading, (int, float)) else float("nan"),
        "calib_hold_residual_max_deg": _max_of(residuals.get("hold_residual_deg")),
        "calib_hinge_residual_max_deg": _max_of(residuals.get("hinge_residual_deg")),
        "calib_pinch_gap_max_mm": _max_of(residuals.get("pinch_gap_mm")),
        "calib_warnings": len(residuals.get("warnings") or ()),
    }


def robot_qa(robot: str, metrics: Mapping[str, Any], held_frames: int) -> dict[str, float]:
    """Robot columns ``<robot>_<metric>`` from ``robot_metrics``' output, plus frames held on bad input."""
    row = {f"{robot}_{k}": float(metrics.get(k, float("nan"))) for k in ROBOT_METRICS}
    row[f"{robot}_held_frames"] = int(held_frames)
    return row


QA_FORMATS = ("csv", "parquet")


def table_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Column order of the QA table: ``recording``, ``hand``, ``status``, ``error``, then every other column in first-seen order."""
    columns: dict[str, None] = dict.fromkeys(("recording", "hand", "status", "error"))
    for row in rows:
        columns.update(dict.fromkeys(row))
    return list(columns)


def table_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as CSV text (``table_columns`` order; a missing or NaN cell is empty)."""
    columns = table_columns(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(row.get(k, "")) for k in columns})
    return buf.getvalue()


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def parquet_available() -> bool:
    """True when pyarrow (the Parquet writer) imports."""
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def write_table_parquet(rows: Sequence[Mapping[str, Any]], path: str) -> None:
    """The rows as a Parquet file at ``path`` (``table_columns`` order, full float precision).

    Column types come from the values: ``recording``/``hand``/``status``/``error`` are strings,
    counts int64, figures float64, ``truncated`` bool; a cell a row lacks (a failed task has no
    figures) or a NaN is null. ``ImportError`` naming the extra when pyarrow is not installed.
    """
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError("the Parquet QA table needs pyarrow: pip install 'fsglove-sdk[batch]'") from None
    columns = table_columns(rows)
    data = {c: [_parquet_cell(row.get(c)) for row in rows] for c in columns}
    for c in ("recording", "hand", "status", "error"):
        data[c] = ["" if v is None else str(v) for v in data[c]]
    arrays = {}
    for c, values in data.items():
        # A column of ints and floats (a figure that came out whole in one row) is float64, not an error.
        if any(isinstance(v, float) for v in values) and all(v is None or isinstance(v, (int, float)) for v in values):
            values = [None if v is None else float(v) for v in values]
        arrays[c] = pa.array(values)
    pq.write_table(pa.table(arrays), path)


def _parquet_cell(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def summary(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts by status, totals of frames/gaps/hours, and mean/max of every numeric QA column over done rows."""
    rows = list(rows)
    status: dict[str, int] = {}
    for row in rows:
        status[str(row.get("status", ""))] = status.get(str(row.get("status", "")), 0) + 1
    done = [r for r in rows if r.get("status") == "done"]
    columns: dict[str, list[float]] = {}
    for row in done:
        for k, v in row.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                columns.setdefault(k, []).append(float(v))
    stats = {}
    for k, values in columns.items():
        a = np.array(values, dtype=float)
        a = a[np.isfinite(a)]
        stats[k] = {"mean": float(a.mean()), "max": float(a.max())} if a.size else {"mean": None, "max": None}
    return {
        "tasks": len(rows),
        "status": status,
        "frames": int(sum(r.get("frames", 0) or 0 for r in done)),
        "hours": float(sum(r.get("duration_s", 0.0) or 0.0 for r in done)) / 3600.0,
        "gaps": int(sum(r.get("gaps", 0) or 0 for r in done)),
        "columns": stats,
    }
