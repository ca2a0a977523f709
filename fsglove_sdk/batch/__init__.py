"""Batch conversion of recording archives: one task per recording and hand, on Ray or local processes.

``run_batch`` drives it (``runner``), ``make_engine`` picks where tasks run (``engine``), the
manifest makes runs resumable (``manifest``), ``qa`` holds the per-recording quality figures.
"""

from fsglove_sdk.batch.engine import EngineError, LocalEngine, RayEngine, make_engine
from fsglove_sdk.batch.inputs import InputError, expand_inputs
from fsglove_sdk.batch.manifest import MANIFEST_NAME, Manifest, ManifestError
from fsglove_sdk.batch.runner import QA_PARQUET, QA_TABLE, SUMMARY, BatchBusy, BatchReport, run_batch

__all__ = ["MANIFEST_NAME", "QA_PARQUET", "QA_TABLE", "SUMMARY", "BatchBusy", "BatchReport", "EngineError", "InputError", "LocalEngine",
           "Manifest", "ManifestError", "RayEngine", "expand_inputs", "make_engine", "run_batch"]  # fmt: skip
