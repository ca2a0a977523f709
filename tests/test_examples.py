"""Every example script runs as a user would run it."""

import runpy
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_read_glove_example_reads_the_simulated_glove(capsys):
    main = runpy.run_path(str(EXAMPLES / "read_glove.py"))["main"]
    assert main("sim:right,seed=5,duration=1.6", max_frames=150) == 150
    out = capsys.readouterr().out
    assert out.count("fresh ") == 3 and "150 frames; CRC errors" in out


def test_calibrated_hand_stream_example_calibrates_and_streams(capsys):
    main = runpy.run_path(str(EXAMPLES / "calibrated_hand_stream.py"))["main"]
    median_gap = main(seed=3)
    out = capsys.readouterr().out
    assert "pinch_little: pinch_little captured" in out and "calibrated frames" in out
    # Free motion: thumb and index tips are apart most of the time, but within a hand's reach.
    assert 0.02 < median_gap < 0.2


def test_examples_run_as_scripts():
    """The CLI entry of each script (``python examples/x.py``) works in a fresh interpreter."""
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "read_glove.py"), "sim:left,seed=2,duration=1.2"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "frames; CRC errors" in result.stdout


def test_systemd_unit_runs_a_real_serve_command():
    """The example unit's ExecStart is an ``fsglove serve`` invocation this CLI accepts."""
    import shlex

    from fsglove_sdk.cli.main import build_parser

    unit = (EXAMPLES / "fsglove-serve.service").read_text()
    sections = {line.strip() for line in unit.splitlines() if line.startswith("[")}
    assert {"[Unit]", "[Service]", "[Install]"} <= sections
    exec_line = next(line for line in unit.splitlines() if line.startswith("ExecStart="))
    argv = shlex.split(exec_line.removeprefix("ExecStart="))
    assert Path(argv[0]).name == "fsglove" and argv[1] == "serve"
    args = build_parser().parse_args(argv[1:])
    assert args.func.__module__ == "fsglove_sdk.cli.serve_cmd"
