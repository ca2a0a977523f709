"""A custom URDF hand through config alone; mimic joints; package:// paths; config errors; outputs and CLI."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

from fsglove_retarget.config import RobotConfigError, config_from_dict, load_robot_config
from fsglove_retarget.outputs import UdpJointSender, write_results
from fsglove_retarget.recording import load_hand_frames, save_hand_frames
from fsglove_retarget.retargeter import MinkRetargeter
from fsglove_retarget.robot import load_robot, resolve_filename


def _finger(name: str, y: float, mimic: bool) -> tuple[str, str]:
    # Document order puts the distal joint before the proximal one, so URDF, MuJoCo and
    # pytorch-kinematics disagree on joint order: everything must go by name.
    links = f'''
  <link name="{name}_prox"><collision><origin xyz="0.025 0 0"/><geometry><box size="0.05 0.015 0.015"/></geometry></collision></link>
  <link name="{name}_dist"><collision><origin xyz="0.02 0 0"/><geometry><cylinder radius="0.007" length="0.04"/></geometry></collision></link>
  <link name="{name}_tip"/>'''
    mimic_tag = f'<mimic joint="{name}_mcp" multiplier="0.8" offset="0.0"/>' if mimic else ""
    joints = f'''
  <joint name="{name}_pip" type="revolute"><parent link="{name}_prox"/><child link="{name}_dist"/><origin xyz="0.05 0 0"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="1.6" effort="1" velocity="5"/>{mimic_tag}</joint>
  <joint name="{name}_mcp" type="revolute"><parent link="palm"/><child link="{name}_prox"/><origin xyz="0.08 {y} 0"/>
    <axis xyz="0 0 1"/><limit lower="-0.3" upper="1.6" effort="1" velocity="5"/></joint>
  <joint name="{name}_abd" type="fixed"><parent link="{name}_dist"/><child link="{name}_tip"/><origin xyz="0.04 0 0"/></joint>'''
    return links, joints


def _write_hand(folder: Path) -> Path:
    parts = [_finger("f1", 0.02, mimic=True), _finger("f2", -0.02, mimic=False)]
    thumb_links = '''
  <link name="th_base"><visual><geometry><mesh filename="package://tiny_hand/meshes/thumb.stl"/></geometry></visual>
    <collision><geometry><sphere radius="0.01"/></geometry></collision></link>
  <link name="th_dist"><collision><origin xyz="0.02 0 0"/><geometry><box size="0.04 0.015 0.015"/></geometry></collision></link>
  <link name="th_tip"/>'''
    thumb_joints = '''
  <joint name="th_rot" type="revolute"><parent link="palm"/><child link="th_base"/><origin xyz="0.02 0.04 -0.01" rpy="0 0 0.8"/>
    <axis xyz="1 0 0"/><limit lower="-0.5" upper="1.5" effort="1" velocity="5"/></joint>
  <joint name="th_flex" type="revolute"><parent link="th_base"/><child link="th_dist"/><origin xyz="0.03 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" effort="1" velocity="5"/></joint>
  <joint name="th_tipj" type="fixed"><parent link="th_dist"/><child link="th_tip"/><origin xyz="0.04 0 0"/></joint>'''
    body = "".join(p[0] for p in parts) + thumb_links + "".join(p[1] for p in parts) + thumb_joints
    urdf = f'<?xml version="1.0"?>\n<robot name="tiny"><link name="palm"><collision><geometry><box size="0.08 0.06 0.02"/></geometry></collision></link>{body}\n</robot>\n'
    (folder / "tiny.urdf").write_text(urdf)
    (folder / "pkgs" / "tiny_hand" / "meshes").mkdir(parents=True)
    (folder / "pkgs" / "tiny_hand" / "meshes" / "thumb.stl").write_text("solid empty\nendsolid empty\n")
    config = '''name = "tiny"
urdf = "tiny.urdf"
palm_link = "palm"
package_dirs = ["pkgs"]
hardware_joints = ["th_rot", "th_flex", "f2_mcp", "f1_mcp", "f2_pip"]
hardware_offset = 0.5

[fingers.thumb]
human = "thumb"
tip_link = "th_tip"

[fingers.a]
human = "index"
tip_link = "f1_tip"

[fingers.b]
human = "middle"
tip_link = "f2_tip"
tip_offset = [0.0, 0.0, 0.0]
'''
    path = folder / "tiny.toml"
    path.write_text(config)
    return path


def test_custom_urdf_hand_by_config(tmp_path: Path, right_model, motion_frames) -> None:
    config = load_robot_config(_write_hand(tmp_path))
    hand = load_robot(config)
    assert set(hand.joint_names) == {"th_rot", "th_flex", "f1_mcp", "f2_mcp", "f2_pip"}
    assert hand.mimic == {"f1_pip": ("f1_mcp", 0.8, 0.0)}
    mj_order = [hand.model.joint(i).name for i in range(hand.model.njnt)]
    assert mj_order != list(hand.joint_names)
    assert resolve_filename("package://tiny_hand/meshes/thumb.stl", tmp_path, config.package_dirs).exists()
    rt = MinkRetargeter(config, right_model)
    for frame in motion_frames[:60]:
        r = rt.step(frame)
        assert np.isfinite(r.positions).all()
        assert np.all(r.positions >= hand.lower - 1e-9) and np.all(r.positions <= hand.upper + 1e-9)
        q = rt._conf.q
        assert q[hand.model.joint("f1_pip").qposadr[0]] == pytest.approx(0.8 * q[hand.model.joint("f1_mcp").qposadr[0]], abs=1e-3)
    named = r.named()
    assert r.hardware == pytest.approx([named[n] + 0.5 for n in config.hardware_joints])
    # Not all of a random motion is reachable for two 9 cm fingers; the reachable part is tracked.
    assert min(r.diagnostics.tip_error_m.values()) < 0.01


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"palm_link": "nope"}, "palm_link 'nope'"),
        ({"fingers": {"a": {"human": "toe", "tip_link": "f1_tip"}}}, "human finger 'toe'"),
        ({"fingers": {"a": {"human": "index", "tip_link": "f1_tip", "tip_offset": [0, 1]}}}, "tip_offset"),
        ({"hardware_joints": ["f1_pip"]}, "hardware_joints"),
        ({"urdf": "missing.urdf"}, "does not exist"),
    ],
)
def test_config_errors_name_the_problem(tmp_path: Path, change: dict, message: str) -> None:
    import tomllib

    raw = tomllib.loads(_write_hand(tmp_path).read_text()) | change
    with pytest.raises(RobotConfigError, match=message):
        load_robot(config_from_dict(raw, tmp_path, "tiny.toml"))


def test_outputs_udp_and_cli(tmp_path: Path, motion_frames) -> None:
    from fsglove_sdk.cli.main import main

    rt = MinkRetargeter("leap_right")
    results = [rt.step(f) for f in motion_frames[:20]]
    npz = np.load(write_results(tmp_path / "a.npz", "leap_right", results))
    assert npz["positions"].shape == (20, 16) and list(npz["joint_names"]) == rt.joint_names()
    rows = (write_results(tmp_path / "a.csv", "leap_right", results)).read_text().splitlines()
    assert len(rows) == 21 and rows[0].split(",")[1] == rt.joint_names()[0]
    from mcap.reader import make_reader

    with (write_results(tmp_path / "a.mcap", "leap_right", results)).open("rb") as fh:
        messages = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert len(messages) == 20 and messages[3]["joints"] == pytest.approx(results[3].named())

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    with UdpJointSender("127.0.0.1", rx.getsockname()[1], "leap_right") as tx:
        tx.send(results[5])
    msg = json.loads(rx.recv(65536))
    rx.close()
    assert msg["hardware"] == pytest.approx(list(results[5].hardware)) and msg["t_ns"] == results[5].frame_time_ns

    rec = save_hand_frames(tmp_path / "rec.npz", motion_frames[:30])
    assert len(load_hand_frames(rec)) == 30
    assert main(["retarget", str(rec), "--robot", "leap_right", "-o", str(tmp_path / "out.csv")]) == 0
    assert len((tmp_path / "out.csv").read_text().splitlines()) == 31
    assert main(["retarget", str(tmp_path / "a.csv"), "-o", str(tmp_path / "x.npz")]) == 2
