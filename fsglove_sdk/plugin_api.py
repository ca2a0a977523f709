"""The public plugin API: what a source, tracker, exporter or retargeter provides.

Third-party packages (and this project's own plugin distributions) implement
these protocols and register a factory under an entry-point group:

=====================  ==================================================
group                  the entry point loads
=====================  ==================================================
``fsglove.sources``    a ``Source`` class (glove input)
``fsglove.trackers``   a ``Tracker`` class (dorsal rigid-body poses)
``fsglove.exporters``  an ``Exporter`` class (writes hand frames to files)
``fsglove.retargeters`` a ``Retargeter`` class (hand → robot joints)
=====================  ==================================================

Every plugin class declares ``api_version = "<major>.<minor>"``; the registry
loads it only when its major equals ``API_VERSION``'s and its minor is not newer.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

from fsglove_sdk.datamodel import GloveFrame, ImuHealth, RigidBodyPose, TrackerHealth

API_VERSION = "1.0"

GROUP_SOURCES = "fsglove.sources"
GROUP_TRACKERS = "fsglove.trackers"
GROUP_EXPORTERS = "fsglove.exporters"
GROUP_RETARGETERS = "fsglove.retargeters"
GROUPS = (GROUP_SOURCES, GROUP_TRACKERS, GROUP_EXPORTERS, GROUP_RETARGETERS)


class Plugin(abc.ABC):
    """Common base: a name and the API version the plugin was written for."""

    api_version: ClassVar[str] = API_VERSION
    name: ClassVar[str] = ""
    description: ClassVar[str] = ""


class Source(Plugin):
    """A glove input that yields synchronized glove frames.

    Sources are context managers; ``frames()`` blocks until the next frame and
    ends when the source is closed or exhausted (a recording, a finite sim run).
    """

    @classmethod
    def from_spec(cls, spec: str) -> "Source":
        """Build the source from the text after ``<name>:`` in a ``--source`` string.

        ``--source sim:left`` calls the ``sim`` source's ``from_spec("left")``;
        ``--source grpc://host:50051`` calls ``grpc``'s with ``"//host:50051"``.
        """
        raise NotImplementedError(f"{cls.__name__} cannot be opened from a --source string")

    @abc.abstractmethod
    def frames(self) -> Iterator[GloveFrame]:
        """Synchronized frames in time order."""

    @abc.abstractmethod
    def health(self) -> list[ImuHealth]:
        """Current health of each IMU stream (16 entries)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop reading and release ports, threads and sockets. Idempotent."""

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Tracker(Plugin):
    """A dorsal tracker yielding timestamped rigid-body poses."""

    @classmethod
    def from_spec(cls, spec: str) -> "Tracker":
        """Build the tracker from the text after ``<name>:`` in a ``--tracker`` string."""
        raise NotImplementedError(f"{cls.__name__} cannot be opened from a --tracker string")

    @abc.abstractmethod
    def health(self) -> TrackerHealth:
        """Rate, dropouts, latency and errors of the connection."""

    @abc.abstractmethod
    def rigid_bodies(self) -> list[str]:
        """Names of the rigid bodies the tracker knows."""

    @abc.abstractmethod
    def poses(self) -> Iterator[RigidBodyPose]:
        """Poses as they arrive; ends when the tracker is closed."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release sockets and threads. Idempotent."""

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Exporter(Plugin):
    """Writes a stream of frames to a file, frame by frame (streaming) or all at once.

    ``file_suffix`` is the default extension (with the dot). Exporters take
    their options as a plain mapping so the CLI and config files can pass them.
    """

    file_suffix: ClassVar[str] = ""

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        self.path = path
        self.options = dict(options or {})

    @abc.abstractmethod
    def write(self, frame: Any) -> None:
        """Append one frame (a hand frame, or a glove frame for raw exporters)."""

    def write_all(self, frames: "Iterator[Any] | list[Any]") -> None:
        """Batch export: write every frame, then close."""
        try:
            for frame in frames:
                self.write(frame)
        finally:
            self.close()

    @abc.abstractmethod
    def close(self) -> None:
        """Flush and finalise the file. Idempotent; what was written survives an error."""

    def __enter__(self) -> "Exporter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Retargeter(Plugin):
    """Maps a calibrated hand frame onto a robot hand's joint positions."""

    @abc.abstractmethod
    def joint_names(self) -> list[str]:
        """Robot joint names, in the order of ``retarget``'s output."""

    @abc.abstractmethod
    def retarget(self, frame: Any) -> Mapping[str, float]:
        """Joint name → position (rad or m) for one hand frame."""
