"""The batch manifest: one JSON file in the output folder recording every task's state.

Each task (one hand of one recording) is keyed ``<name>/<hand>`` and holds the input URL, its
content hash, the parameters' hash, ``status`` (``done``/``failed``), the outputs (relative to
the output folder), the error, the QA row and the worker's figures. The file is rewritten under
a temporary name and renamed after every finished task, so a killed driver leaves the manifest
of everything finished before it. Recordings' hands and hashes are kept too (``inputs``) so a
re-run plans only what is new or changed.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from typing import Any

MANIFEST_NAME = "batch-manifest.json"
MANIFEST_FORMAT = "fsglove-batch-manifest"
MANIFEST_VERSION = 1


class ManifestError(ValueError):
    """A manifest file that cannot be used; the message names the file and the problem."""


def params_hash(params: dict[str, Any]) -> str:
    """Short stable hash of the conversion parameters (formats, robots, SDK version)."""
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


class Manifest:
    """The manifest of one output folder, loaded (or new) and saved atomically."""

    def __init__(self, out_dir: str) -> None:
        self.path = os.path.join(out_dir, MANIFEST_NAME)
        self.tasks: dict[str, dict[str, Any]] = {}
        self.inputs: dict[str, dict[str, Any]] = {}
        if os.path.exists(self.path):
            self._load()

    def _load(self) -> None:
        try:
            with open(self.path, encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ManifestError(f"{self.path}: not a readable batch manifest ({exc}); move it away to start afresh") from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            raise ManifestError(f"{self.path}: not an fsglove batch manifest (format {data.get('format') if isinstance(data, dict) else None!r})")
        if data.get("version") != MANIFEST_VERSION:
            raise ManifestError(f"{self.path}: manifest version {data.get('version')!r}, this SDK reads {MANIFEST_VERSION}")
        tasks, inputs = data.get("tasks", {}), data.get("inputs", {})
        if not isinstance(tasks, dict) or not isinstance(inputs, dict):
            raise ManifestError(f"{self.path}: 'tasks' and 'inputs' must be objects")
        self.tasks, self.inputs = tasks, inputs

    def is_done(self, key: str, sha256: str, params: str, out_dir: str) -> bool:
        """True when ``key`` finished with this input content and parameters and its outputs are all there."""
        t = self.tasks.get(key)
        return bool(t and t.get("status") == "done" and t.get("sha256") == sha256 and t.get("params") == params
                    and all(os.path.isfile(os.path.join(out_dir, o)) for o in t.get("outputs", [])))  # fmt: skip

    def failed_before(self, key: str, sha256: str, params: str) -> bool:
        """True when ``key`` failed before on this same content and parameters."""
        t = self.tasks.get(key)
        return bool(t and t.get("status") == "failed" and t.get("sha256") == sha256 and t.get("params") == params)

    def save(self) -> None:
        """Write the manifest atomically (temporary file in the same folder, then rename)."""
        data = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "inputs": self.inputs, "tasks": self.tasks}
        folder = os.path.dirname(self.path) or "."
        fd, name = tempfile.mkstemp(dir=folder, prefix=".batch-manifest.partial-", suffix=".json")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(data, f, indent=1, sort_keys=True, allow_nan=False, default=_jsonable)
                f.flush()
                os.fsync(f.fileno())
            os.replace(name, self.path)
        except BaseException:
            try:
                os.unlink(name)
            except FileNotFoundError:
                pass
            raise


def _jsonable(v: Any) -> Any:
    if hasattr(v, "tolist"):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON")
