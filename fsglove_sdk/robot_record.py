"""A robot hand's commanded and measured joints, recorded beside the glove data (``fsglove teleop --record``).

Two channels per robot, declared on an exporter with custom channels (the MCAP exporter's
``add_channel`` / ``write_message``), both with the ``fsglove.RobotJointState`` JSON schema:

==============================  =====================================================================
topic                           content
==============================  =====================================================================
``/robot/<robot>/commanded``    each goal written to the hardware, after clamp and slew; log time =
                                when the goal packet was written
``/robot/<robot>/measured``     each present position / velocity / current read back (at the output's
                                lower telemetry rate); log time = when the read went out (the servos
                                sample then)
==============================  =====================================================================

Positions are in the retargeter's (model) frame, rad (a LEAP motor angle is that + π);
velocities rad/s; currents A. Times are host ``time.monotonic_ns``, the clock of the glove
frames' ``host_time_ns``, so the channels line up with ``/glove/<hand>/imu``.

``teleop_record_sinks`` builds the recording inside a ``ProcessSink`` child: the MCAP
encoding (1–14 ms of Python per frame, the mesh frames the most) then never holds the
interpreter the live loop needs; the loop's side pays one pickle per frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsglove_sdk.pipeline import ExporterSink, LiveFrame

_ARRAY = {"type": "array", "items": {"type": ["number", "null"]}}  # null: not reported

ROBOT_JOINT_STATE_SCHEMA: dict[str, Any] = {
    "title": "fsglove.RobotJointState",
    "description": "Robot joint state: positions in the retargeter's model frame (rad), velocities (rad/s), motor currents (A)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": _ARRAY,
        "velocity": _ARRAY,
        "current": _ARRAY,
    },
    "required": ["timestamp", "name", "position"],
}
"""Like ``sensor_msgs/JointState`` (``name``, ``position``, ``velocity``) with motor ``current`` in A instead of effort."""


def commanded_topic(robot: str) -> str:
    """Topic of the goals written to ``robot`` (``/robot/leap_right/commanded``)."""
    return f"/robot/{robot}/commanded"


def measured_topic(robot: str) -> str:
    """Topic of what ``robot`` measured (``/robot/leap_right/measured``)."""
    return f"/robot/{robot}/measured"


def _floats(a: Any) -> list[float]:
    # Non-finite values (a servo that reported nothing) become None: JSON has no NaN.
    return [v if np.isfinite(v) else None for v in np.asarray(a, dtype=float).tolist()]


def joint_state_message(time_ns: int, names: tuple[str, ...], positions: Any, velocities: Any = None,
                        currents: Any = None) -> dict[str, Any]:  # fmt: skip
    """The ``fsglove.RobotJointState`` message: ``(J,)`` positions (rad), optional velocities (rad/s) and currents (A)."""
    ns = max(int(time_ns), 0)
    msg: dict[str, Any] = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "name": list(names),
                           "position": _floats(positions)}  # fmt: skip
    if velocities is not None:
        msg["velocity"] = _floats(velocities)
    if currents is not None:
        msg["current"] = _floats(currents)
    return msg


class RobotRecordSink(ExporterSink):
    """Feeds a raw exporter (glove and hand frames) and the robot's commanded and measured joints.

    Each ``RobotCommand`` and each ``RobotTelemetry`` a frame carries (``LiveFrame.robot_command``,
    ``robot_telemetry``) is written once: a frame that wrote no goal (torque off) or saw no new
    measurement adds nothing to that channel.

    Args:
        exporter: An exporter with ``add_channel(topic, schema)`` and ``write_message(topic, time_ns, message)``.
        robot: Robot name in the topics (``leap_right``).
    """

    def __init__(self, exporter: Any, robot: str) -> None:
        super().__init__(exporter, raw=True)
        self.robot = robot
        self.commanded_topic = commanded_topic(robot)
        self.measured_topic = measured_topic(robot)
        exporter.add_channel(self.commanded_topic, ROBOT_JOINT_STATE_SCHEMA)
        exporter.add_channel(self.measured_topic, ROBOT_JOINT_STATE_SCHEMA)
        self._command_ns = -1
        self._measured_ns = -1
        self.commanded = 0
        """Commanded messages written."""
        self.measured = 0
        """Measured messages written."""

    def write(self, item: LiveFrame) -> None:
        super().write(item)
        cmd = item.robot_command
        if cmd is not None and cmd.time_ns > self._command_ns:
            self._command_ns = cmd.time_ns
            self.exporter.write_message(self.commanded_topic, cmd.time_ns, joint_state_message(cmd.time_ns, cmd.joint_names, cmd.positions))
            self.commanded += 1
        tel = item.robot_telemetry
        if tel is not None and tel.time_ns > self._measured_ns:
            self._measured_ns = tel.time_ns
            msg = joint_state_message(tel.time_ns, tel.joint_names, tel.positions, tel.velocities, tel.currents)
            self.exporter.write_message(self.measured_topic, tel.time_ns, msg)
            self.measured += 1


def teleop_record_sinks(path: str, profile_path: str, robot: str, metadata: dict[str, str]) -> list[RobotRecordSink]:
    """``fsglove teleop --record``'s sink (a ``ProcessSink`` factory): the MCAP exporter at ``path`` with the
    profile at ``profile_path`` and ``metadata`` in its metadata, and ``robot``'s joint channels."""
    from fsglove_sdk.calibration.profile import load_profile
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS
    from fsglove_sdk.registry import load

    exporter = load(GROUP_EXPORTERS, "mcap")(path, {"profiles": [load_profile(profile_path)], "metadata": metadata})
    return [RobotRecordSink(exporter, robot)]
