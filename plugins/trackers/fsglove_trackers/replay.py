"""Recorded poses: a JSON-lines file format, its reader and writer, and the replay tracker.

Format ``fsglove-poses`` version 1, one JSON object per line::

    {"format": "fsglove-poses", "version": 1}
    {"body": "hand", "tracker_time_ns": 0, "host_time_ns": 1000, "p": [x, y, z], "q": [w, x, y, z], "valid": true}
    ...

Positions in metres, quaternions w,x,y,z, times int ns. ``.npz`` files hold the
same columns as arrays: ``body`` (N,) str, ``tracker_time_ns`` and ``host_time_ns``
(N,) int64, ``p`` (N, 3), ``q`` (N, 4), ``valid`` (N,) bool. Reading names the file
and line of anything wrong; a last line cut short by a crash is dropped and counted.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.tracking import HealthCounter, TrackerHealth

FORMAT = "fsglove-poses"
VERSION = 1
_KEYS = {"body", "tracker_time_ns", "host_time_ns", "p", "q", "valid"}


class PoseFileError(ValueError):
    """A pose file that cannot be read; the message names the file and the line."""


@dataclass(frozen=True)
class PoseRecording:
    """Poses read from a file, plus how many torn trailing lines were dropped."""

    poses: list[RigidBodyPose]
    truncated_lines: int = 0


class PoseWriter:
    """Appends poses to a JSON-lines file, flushed per pose so a crash keeps what was written."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._f = self.path.open("w", encoding="utf-8")
        self._f.write(json.dumps({"format": FORMAT, "version": VERSION}) + "\n")
        self._f.flush()

    def write(self, pose: RigidBodyPose) -> None:
        self._f.write(json.dumps({
            "body": pose.body, "tracker_time_ns": int(pose.tracker_time_ns), "host_time_ns": int(pose.host_time_ns),
            "p": [float(v) for v in pose.world_p_body], "q": [float(v) for v in pose.world_q_body], "valid": bool(pose.valid),
        }) + "\n")  # fmt: skip
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> "PoseWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_poses(path: str | os.PathLike, poses: Iterable[RigidBodyPose]) -> Path:
    """Write ``poses`` as JSON lines, or as arrays when ``path`` ends in ``.npz``."""
    path = Path(path)
    if path.suffix == ".npz":
        poses = list(poses)
        np.savez(
            path, body=np.array([p.body for p in poses], dtype=str),
            tracker_time_ns=np.array([p.tracker_time_ns for p in poses], dtype=np.int64),
            host_time_ns=np.array([p.host_time_ns for p in poses], dtype=np.int64),
            p=np.array([p.world_p_body for p in poses], dtype=float).reshape(-1, 3),
            q=np.array([p.world_q_body for p in poses], dtype=float).reshape(-1, 4),
            valid=np.array([p.valid for p in poses], dtype=bool),
        )  # fmt: skip
        return path
    with PoseWriter(path) as writer:
        for pose in poses:
            writer.write(pose)
    return path


def _vector(value: object, n: int, where: str, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    ):
        raise PoseFileError(f"{where}: {key!r} must be {n} finite numbers, got {value!r}")
    return np.asarray(value, dtype=float)


def _int(value: object, where: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PoseFileError(f"{where}: {key!r} must be an integer (ns), got {value!r}")
    return value


def _pose_from_json(obj: object, where: str) -> RigidBodyPose:
    if not isinstance(obj, dict):
        raise PoseFileError(f"{where}: expected a JSON object")
    if obj.keys() != _KEYS:
        raise PoseFileError(f"{where}: keys must be {sorted(_KEYS)}; missing {sorted(_KEYS - obj.keys())}, "
                            f"unknown {sorted(obj.keys() - _KEYS)}")  # fmt: skip
    if not isinstance(obj["body"], str) or not obj["body"]:
        raise PoseFileError(f"{where}: 'body' must be a non-empty string")
    if not isinstance(obj["valid"], bool):
        raise PoseFileError(f"{where}: 'valid' must be true or false")
    q = _vector(obj["q"], 4, where, "q")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 0.01:
        raise PoseFileError(f"{where}: 'q' is not a unit quaternion (norm {norm:.4f})")
    return RigidBodyPose(obj["body"], _int(obj["tracker_time_ns"], where, "tracker_time_ns"),
                         _int(obj["host_time_ns"], where, "host_time_ns"), _vector(obj["p"], 3, where, "p"), q / norm,
                         obj["valid"])  # fmt: skip


def read_poses(path: str | os.PathLike) -> PoseRecording:
    """Every pose in a file written by ``write_poses`` (or by hand in the same format)."""
    path = Path(path)
    if path.suffix == ".npz":
        return _read_npz(path)
    try:
        lines = path.read_text(encoding="utf-8").split("\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise PoseFileError(f"{path}: cannot read: {exc}") from None
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise PoseFileError(f"{path}:1: not a {FORMAT} file (first line must be the format header)")
    if header.get("version") != VERSION:
        raise PoseFileError(f"{path}:1: {FORMAT} version {header.get('version')!r} is not supported (reads {VERSION})")
    poses, truncated = [], 0
    last = len(lines) - 1
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        where = f"{path}:{n}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            if n - 1 == last:
                truncated += 1
                continue
            raise PoseFileError(f"{where}: not JSON: {exc.msg}") from None
        poses.append(_pose_from_json(obj, where))
    return PoseRecording(poses, truncated)


def _read_npz(path: Path) -> PoseRecording:
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in ("body", "tracker_time_ns", "host_time_ns", "p", "q", "valid")}
    except KeyError as exc:
        raise PoseFileError(f"{path}: missing array {exc.args[0]!r}") from None
    except (OSError, ValueError) as exc:
        raise PoseFileError(f"{path}: cannot read: {exc}") from None
    n = len(arrays["body"])
    shapes = {"tracker_time_ns": (n,), "host_time_ns": (n,), "p": (n, 3), "q": (n, 4), "valid": (n,)}
    for key, shape in shapes.items():
        if arrays[key].shape != shape:
            raise PoseFileError(f"{path}: array {key!r} has shape {arrays[key].shape}, expected {shape}")
    if not (np.all(np.isfinite(arrays["p"])) and np.all(np.isfinite(arrays["q"]))):
        raise PoseFileError(f"{path}: 'p' or 'q' holds non-finite values")
    norms = np.linalg.norm(arrays["q"], axis=1)
    if np.any(np.abs(norms - 1.0) > 0.01):
        raise PoseFileError(f"{path}: 'q' row {int(np.argmax(np.abs(norms - 1.0)))} is not a unit quaternion")
    return PoseRecording([
        RigidBodyPose(str(arrays["body"][i]), int(arrays["tracker_time_ns"][i]), int(arrays["host_time_ns"][i]),
                      arrays["p"][i].copy(), arrays["q"][i] / norms[i], bool(arrays["valid"][i]))
        for i in range(n)
    ])  # fmt: skip


class ReplayTracker(Tracker):
    """Plays a pose file back.

    Args:
        path: A ``.jsonl`` or ``.npz`` pose file.
        realtime: Pace poses by their recorded host times (times ``1/speed``) and
            re-stamp ``host_time_ns`` with the playback time; False yields them at once, unchanged.
        speed: Playback speed factor.
    """

    name = "replay"
    description = "poses from a recorded fsglove-poses file (.jsonl or .npz)"

    def __init__(self, path: str | os.PathLike, realtime: bool = False, speed: float = 1.0) -> None:
        if speed <= 0:
            raise ValueError(f"replay tracker: speed must be > 0, got {speed}")
        self.path = Path(path)
        self.recording = read_poses(self.path)
        self.realtime = realtime
        self.speed = float(speed)
        self._stop = threading.Event()
        self._health = HealthCounter(f"replay:{self.path}")

    @classmethod
    def from_spec(cls, spec: str) -> "ReplayTracker":
        """``path[,realtime][,speed=2]``."""
        path, *options = [part.strip() for part in spec.split(",")]
        kwargs: dict[str, object] = {}
        for option in options:
            key, _, value = option.partition("=")
            if key == "realtime":
                kwargs["realtime"] = True
            elif key == "speed":
                try:
                    kwargs["speed"] = float(value)
                except ValueError:
                    raise ValueError(f"replay tracker: speed={value!r} is not a number") from None
            else:
                raise ValueError(f"replay tracker: unknown option {key!r} in {spec!r}; use realtime, speed=")
        if not path:
            raise ValueError("replay tracker: give a pose file, e.g. replay:poses.jsonl")
        return cls(path, **kwargs)  # type: ignore[arg-type]

    def rigid_bodies(self) -> list[str]:
        return list(dict.fromkeys(p.body for p in self.recording.poses))

    def poses(self) -> Iterator[RigidBodyPose]:
        poses = self.recording.poses
        if not poses:
            return
        self._health.set_connected(True)
        t0_rec, t0 = poses[0].host_time_ns, time.monotonic_ns()
        for pose in poses:
            if self._stop.is_set():
                break
            if self.realtime:
                due = t0 + round((pose.host_time_ns - t0_rec) / self.speed)
                wait = due - time.monotonic_ns()
                if wait > 0 and self._stop.wait(wait / 1e9):
                    break
                pose = RigidBodyPose(pose.body, pose.tracker_time_ns, time.monotonic_ns(), pose.world_p_body,
                                     pose.world_q_body, pose.valid)  # fmt: skip
            self._health.frame(pose.host_time_ns)
            self._health.pose(pose)
            yield pose
        self._health.set_connected(False)

    def health(self) -> TrackerHealth:
        return self._health.snapshot()

    def close(self) -> None:
        self._stop.set()
