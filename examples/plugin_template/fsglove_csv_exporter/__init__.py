"""A minimal third-party exporter: one CSV row per hand frame (time, hand, 21 keypoints in m)."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from typing import Any

from fsglove_sdk.hand.model_data import KEYPOINT_NAMES
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter


class CsvKeypointExporter(Exporter):
    """Streams ``HandFrame`` keypoints to CSV; option ``delimiter`` (default ``,``)."""

    api_version = "1.0"
    name = "csv-keypoints"
    description = "hand keypoints as CSV (example plugin)"
    file_suffix = ".csv"

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(path, options)
        self._file = open(path, "w", newline="")
        self._csv = csv.writer(self._file, delimiter=str(self.options.get("delimiter", ",")))
        self._csv.writerow(["time_ns", "hand"] + [f"{n}_{a}" for n in KEYPOINT_NAMES for a in "xyz"])

    def write(self, frame: Any) -> None:
        if not isinstance(frame, HandFrame):
            raise TypeError(f"CsvKeypointExporter.write: expected HandFrame, got {type(frame).__name__}")
        self._csv.writerow([frame.frame_time_ns, frame.hand.value] + [f"{v:.6f}" for v in frame.keypoints.reshape(-1)])

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
