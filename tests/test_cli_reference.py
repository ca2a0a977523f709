"""Every CLI command's --help works, and docs/cli.md is what the CLI generates today."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fsglove_sdk.cli.main import build_parser, main
from fsglove_sdk.cli.reference import cli_reference, command_help, walk_commands

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = [path[1:] for path, _, _ in walk_commands(build_parser())]


def test_walk_reaches_nested_subcommands():
    names = {" ".join(c) for c in COMMANDS}
    for expected in ("", "report", "imu scan", "imu setup", "model export", "profile show", "trackers monitor"):
        assert expected in names


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "fsglove")
def test_help_exits_zero(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: fsglove" + "".join(f" {c}" for c in command))


def test_help_of_installed_script_runs():
    result = subprocess.run([sys.executable, "-m", "fsglove_sdk.cli.main", "report", "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "--truth" in result.stdout and "--profile" in result.stdout


def test_committed_reference_matches_the_cli():
    committed = (ROOT / "docs" / "cli.md").read_text()
    assert committed == cli_reference(), "docs/cli.md is out of date: run 'make docs'"


def test_reference_holds_every_help_text_and_ignores_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    text = cli_reference()
    parser = build_parser()
    for path, sub, _ in walk_commands(parser):
        assert f"## {' '.join(path)}\n" in text
        assert command_help(sub).rstrip() in text
    assert text == (ROOT / "docs" / "cli.md").read_text()


def test_check_mode_detects_a_stale_file(tmp_path):
    from fsglove_sdk.cli.reference import main as reference_main

    out = tmp_path / "cli.md"
    assert reference_main([str(out)]) == 0
    assert reference_main([str(out), "--check"]) == 0
    out.write_text(out.read_text().replace("report", "rapport", 1))
    assert reference_main([str(out), "--check"]) == 1
