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
``fsglove.robot_outputs`` a ``RobotOutput`` class (robot joints → hardware)
=====================  ==================================================

Every plugin class declares ``api_version = "<major>.<minor>"``; the registry
loads it only when its major equals ``API_VERSION``'s and its minor is not newer.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

from fsglove_sdk.datamodel import GloveFrame, ImuHealth, RigidBodyPose, TrackerHealth

API_VERSION = "1.0"

GROUP_SOURCES = "fsglove.sources"
GROUP_TRACKERS = "fsglove.trackers"
GROUP_EXPORTERS = "fsglove.exporters"
GROUP_RETARGETERS = "fsglove.retargeters"
GROUP_ROBOT_OUTPUTS = "fsglove.robot_outputs"
GROUPS = (GROUP_SOURCES, GROUP_TRACKERS, GROUP_EXPORTERS, GROUP_RETARGETERS, GROUP_ROBOT_OUTPUTS)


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

    def calibration_captured(self, step: str) -> None:
        """Told by a guided calibration that it captured ``step`` (``"solved"`` after the solve).

        A glove ignores it. The simulated glove's guided user (``sim:…,script=guided``) holds
        each pose until this says it was captured, as a person follows the app.
        """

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
    """Maps a calibrated hand frame onto a robot hand's joint positions.

    A retargeter with slow work that can wait until the frame's command has gone out (live,
    ``pipeline.RetargetStage(refine_within_s=...)``) also offers ``step(frame, refine=False)``,
    ``refine(deadline_ns)`` (that work, no later than ``deadline_ns`` on ``time.monotonic_ns``)
    and optionally ``prepare()`` (what its first frames would otherwise solve), as the mink one does.
    """

    @abc.abstractmethod
    def joint_names(self) -> list[str]:
        """Robot joint names, in the order of ``retarget``'s output."""

    @abc.abstractmethod
    def retarget(self, frame: Any) -> Mapping[str, float]:
        """Joint name → position (rad or m) for one hand frame."""


@dataclass(frozen=True)
class RobotTelemetry:
    """What a robot output last measured on its hardware.

    Attributes:
        time_ns: Host time of the measurement (e.g. when the read went out), ns (``time.monotonic_ns`` clock, as frames' ``host_time_ns``).
        joint_names: Order of the arrays.
        positions: ``(J,)`` measured joint positions in the retargeter's (model) frame, rad.
        currents: ``(J,)`` motor currents, A (NaN where the hardware does not report one).
        velocities: ``(J,)`` joint velocities, rad/s, or ``None`` where the hardware does not report them.
    """

    time_ns: int
    joint_names: tuple[str, ...]
    positions: Any
    currents: Any
    velocities: Any = None


@dataclass(frozen=True)
class RobotCommand:
    """The goal a robot output last sent to its hardware, after its safety layer (limits, slew).

    Attributes:
        time_ns: Host time the goal packet was written, ns (``time.monotonic_ns`` clock).
        joint_names: Order of ``positions``.
        positions: ``(J,)`` goal joint positions in the retargeter's (model) frame, rad.
    """

    time_ns: int
    joint_names: tuple[str, ...]
    positions: Any


class RobotOutput(Plugin):
    """Drives a robot hand from retargeted joint positions, with its own safety layer.

    ``robots`` lists the robot config names it drives (``"leap_right"``). Lifecycle:
    ``open`` → ``start`` (connect, configure, torque on, ramp from the measured pose) →
    ``command`` once per frame → ``close`` (torque off). ``close`` is idempotent and must be
    safe to call after any error; use the output as a context manager.
    """

    robots: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def open(cls, robot: str, port: str, options: Mapping[str, Any] | None = None) -> "RobotOutput":
        """An output for ``robot`` on ``port`` (not yet connected); ``options`` are plugin specific."""
        raise NotImplementedError(f"{cls.__name__} cannot be opened by robot name and port")

    @classmethod
    def simulator(cls, robot: str, options: Mapping[str, Any] | None = None) -> Any:
        """A simulated device for ``robot``: a context manager with a ``port`` attribute to ``open``."""
        raise NotImplementedError(f"{cls.__name__} has no simulated device")

    @abc.abstractmethod
    def start(self) -> None:
        """Connect, check the hardware, configure it and move to the first command safely."""

    @abc.abstractmethod
    def command(self, joints: Mapping[str, float], time_ns: int) -> None:
        """Send joint name → position (rad, the retargeter's model frame) taken at host time ``time_ns``."""

    @abc.abstractmethod
    def telemetry(self) -> RobotTelemetry | None:
        """The latest measurement, or ``None`` before the first."""

    def last_command(self) -> RobotCommand | None:
        """The latest goal written to the hardware, or ``None`` (none yet, or this output does not tell)."""
        return None

    @abc.abstractmethod
    def stats(self) -> Mapping[str, Any]:
        """Counters and state for display: packets, errors, safety interventions."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop driving the hardware (torque off) and release the port. Idempotent."""

    def __enter__(self) -> "RobotOutput":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
