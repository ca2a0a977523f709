"""The plugin template installs as a real distribution and is found through entry points."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.plugin_api import GROUP_EXPORTERS
from fsglove_sdk.registry import discover

TEMPLATE = Path(__file__).resolve().parents[3] / "examples" / "plugin_template"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """Build a wheel of the template and install it into a fresh target folder (not the shared venv)."""
    root = tmp_path_factory.mktemp("template")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(pip + ["wheel", "--no-deps", "--no-build-isolation", "-w", str(root / "dist"), str(TEMPLATE)],
                   check=True, capture_output=True, cwd=root)  # fmt: skip
    wheel = next((root / "dist").glob("fsglove_csv_exporter-*.whl"))
    subprocess.run(pip + ["install", "--no-deps", "--no-index", "--target", str(root / "site"), str(wheel)],
                   check=True, capture_output=True)  # fmt: skip
    return root / "site"


def test_installed_template_is_discovered_and_listed(installed, monkeypatch, tmp_path, frames_right):
    monkeypatch.syspath_prepend(str(installed))
    info = {i.name: i for i in discover(GROUP_EXPORTERS)}["csv-keypoints"]
    assert info.ok and info.distribution == "fsglove-csv-exporter" and info.version == "0.1.0"
    path = tmp_path / "kp.csv"
    info.obj(str(path)).write_all(frames_right[:3])
    rows = path.read_text().splitlines()
    assert len(rows) == 4
    np.testing.assert_allclose([float(v) for v in rows[1].split(",")[2:]], frames_right[0].keypoints.reshape(-1), atol=1e-6)
    env = {"PYTHONPATH": str(installed), "COLUMNS": "200", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-m", "fsglove_sdk.cli.main", "plugins", "--group", GROUP_EXPORTERS],
                         capture_output=True, text=True, env=env, timeout=60)  # fmt: skip
    assert "csv-keypoints" in out.stdout and "fsglove-csv-exporter" in out.stdout, out.stdout + out.stderr
    sys.modules.pop("fsglove_csv_exporter", None)
