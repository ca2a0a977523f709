"""Robot joints into a recording: each goal and each measurement once, read back with the mcap reader."""

import json

import numpy as np
from mcap.reader import make_reader

from fsglove_sdk.pipeline import LiveFrame, Pipeline, RobotStage
from fsglove_sdk.plugin_api import RobotCommand, RobotTelemetry
from fsglove_sdk.robot_record import ROBOT_JOINT_STATE_SCHEMA, RobotRecordSink, commanded_topic, measured_topic

from fsglove_exporters.mcap_writer import McapExporter
from test_pipeline import frames

NAMES = ("j0", "j1")


class SeqJoints:
    """Stands in for the retarget stage: joint j0 = the frame's sequence number."""

    name = "retarget"

    def step(self, item: LiveFrame) -> LiveFrame:
        item.robot = {"j0": float(item.glove.seq)}
        return item


class TwoJointOutput:
    """Writes a goal for every command but the third (as if torque were off then); measures every other one."""

    def __init__(self) -> None:
        self.n = 0
        self._command: RobotCommand | None = None
        self._telemetry: RobotTelemetry | None = None

    def command(self, joints, time_ns: int) -> None:
        self.n += 1
        if self.n != 3:
            self._command = RobotCommand(1000 * self.n, NAMES, np.array([joints["j0"], -0.5 * self.n]))
        if self.n % 2 == 0:
            self._telemetry = RobotTelemetry(1000 * self.n + 1, NAMES, np.array([0.1, 0.2]), np.array([0.01, np.nan]), None)

    def last_command(self) -> RobotCommand | None:
        return self._command

    def telemetry(self) -> RobotTelemetry | None:
        return self._telemetry


def test_each_goal_and_measurement_is_written_once(tmp_path):
    import jsonschema

    path = tmp_path / "robot.mcap"
    sink = RobotRecordSink(McapExporter(str(path)), "two_joint")
    report = Pipeline([SeqJoints(), RobotStage(TwoJointOutput())], [sink]).run(frames(8))
    assert report.frames_out == 8 and not report.sink_errors
    got = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            got.setdefault(channel.topic, []).append((schema.name, message.log_time, json.loads(message.data)))
    commanded, measured = got[commanded_topic("two_joint")], got[measured_topic("two_joint")]
    assert [t for _, t, _ in commanded] == [1000 * n for n in (1, 2, 4, 5, 6, 7, 8)]  # none for the third frame
    assert [m["position"] for _, _, m in commanded] == [[n - 1.0, -0.5 * n] for n in (1, 2, 4, 5, 6, 7, 8)]
    assert [t for _, t, _ in measured] == [1000 * n + 1 for n in (2, 4, 6, 8)]
    assert measured[0][2] == {"timestamp": {"sec": 0, "nsec": 2001}, "name": ["j0", "j1"], "position": [0.1, 0.2],
                              "current": [0.01, None]}  # fmt: skip
    for schema, _, msg in commanded + measured:
        assert schema == "fsglove.RobotJointState"
        jsonschema.validate(msg, ROBOT_JOINT_STATE_SCHEMA)
    assert len(got["/glove/right/imu"]) == 8 and (sink.commanded, sink.measured) == (7, 4)
