"""Where retargeted joint commands go: arrays in a file (.npz / .csv / .mcap) or JSON over UDP."""

from __future__ import annotations

import csv
import json
import socket
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fsglove_retarget.retargeter import RetargetResult

OUTPUT_SUFFIXES = (".npz", ".csv", ".mcap")


def result_message(result: RetargetResult, robot: str) -> dict:
    """The JSON-able command for one result: time (ns), named positions (rad), hardware vector, pinch state."""
    d = result.diagnostics
    return {
        "t_ns": result.frame_time_ns,
        "robot": robot,
        "joints": result.named(),
        "hardware": [float(v) for v in result.hardware],
        "pinched": list(d.pinched),
        "valid": d.valid_input and d.solver_ok,
    }


def write_results(path: str | Path, robot: str, results: Sequence[RetargetResult]) -> Path:
    """Write a retargeted trajectory; the suffix picks the format (``OUTPUT_SUFFIXES``)."""
    p = Path(path)
    if p.suffix not in OUTPUT_SUFFIXES:
        raise ValueError(f"{p}: output must end in one of {', '.join(OUTPUT_SUFFIXES)}")
    names = list(results[0].joint_names) if results else []
    times = np.array([r.frame_time_ns for r in results], dtype=np.int64)
    q = np.array([r.positions for r in results]).reshape(len(results), len(names))
    hw = np.array([r.hardware for r in results]).reshape(len(results), -1)
    tip_err = np.array([[r.diagnostics.tip_error_m.get(f, np.nan) for f in results[0].diagnostics.tip_error_m] for r in results]) if results else np.zeros((0, 0))
    if p.suffix == ".npz":
        np.savez(p, robot=robot, joint_names=np.array(names), times_ns=times, positions=q, hardware=hw, tip_error_m=tip_err)
    elif p.suffix == ".csv":
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_ns"] + names + [f"hw{k}" for k in range(hw.shape[1])])
            for t, row, hrow in zip(times, q, hw):
                w.writerow([int(t)] + [f"{v:.9g}" for v in row] + [f"{v:.9g}" for v in hrow])
    else:
        from mcap.writer import Writer

        with p.open("wb") as fh:
            writer = Writer(fh)
            writer.start()
            schema = writer.register_schema("fsglove.RobotJointCommand", "jsonschema", json.dumps({"type": "object"}).encode())
            channel = writer.register_channel(f"/robot/{robot}/joints", "json", schema)
            for r in results:
                writer.add_message(channel, r.frame_time_ns, json.dumps(result_message(r, robot)).encode(), r.frame_time_ns)
            writer.finish()
    return p


class UdpJointSender:
    """Sends each result as one JSON datagram (``result_message``) to ``(host, port)``."""

    def __init__(self, host: str, port: int, robot: str) -> None:
        self.address = (host, int(port))
        self.robot = robot
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0

    def send(self, result: RetargetResult) -> None:
        self._sock.sendto(json.dumps(result_message(result, self.robot)).encode(), self.address)
        self.sent += 1

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "UdpJointSender":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_address(text: str) -> tuple[str, int]:
    """``"host:port"`` → ``(host, port)``; ``ValueError`` naming the problem."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"UDP address {text!r} must be host:port with a port in 1..65535")
    return host, int(port)
