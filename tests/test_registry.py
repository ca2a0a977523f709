"""Plugin discovery through real entry points: temporary distributions put on sys.path."""

import subprocess
import sys
import textwrap

import pytest

from fsglove_sdk.cli.main import main
from fsglove_sdk.plugin_api import GROUP_EXPORTERS
from fsglove_sdk.registry import PluginError, check_api_version, discover, load


@pytest.fixture
def plugin_dists(tmp_path, monkeypatch):
    """Three installed-looking distributions: a good exporter, a broken one, and one too new."""
    (tmp_path / "good_exporter.py").write_text(
        textwrap.dedent(
            """
            from fsglove_sdk.plugin_api import Exporter

            class GoodExporter(Exporter):
                name = "good"
                def write(self, frame):
                    pass
                def close(self):
                    pass

            class FutureExporter(GoodExporter):
                api_version = "1.99"

            class NotAnExporter:
                pass
            """
        )
    )
    (tmp_path / "broken_exporter.py").write_text("raise ImportError('needs libfoo')\n")
    entries = {
        "good-exporter": "good = good_exporter:GoodExporter\nfuture = good_exporter:FutureExporter\n",
        "broken-exporter": "broken = broken_exporter:Thing\nwrongkind = good_exporter:NotAnExporter\n",
    }
    for dist, eps in entries.items():
        info = tmp_path / f"{dist.replace('-', '_')}-1.2.3.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.2.3\n")
        (info / "entry_points.txt").write_text(f"[{GROUP_EXPORTERS}]\n{eps}")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for mod in ("good_exporter", "broken_exporter"):
        sys.modules.pop(mod, None)


def test_discovery_reports_broken_plugins_without_stopping_others(plugin_dists):
    infos = {i.name: i for i in discover(GROUP_EXPORTERS)}
    assert infos["good"].ok and infos["good"].distribution == "good-exporter" and infos["good"].version == "1.2.3"
    assert not infos["broken"].ok and "needs libfoo" in infos["broken"].error
    assert not infos["wrongkind"].ok and "not a subclass of Exporter" in infos["wrongkind"].error
    assert not infos["future"].ok and "newer than core API" in infos["future"].error


def test_load_by_name(plugin_dists):
    assert load(GROUP_EXPORTERS, "good").__name__ == "GoodExporter"
    with pytest.raises(PluginError, match="broken.*needs libfoo"):
        load(GROUP_EXPORTERS, "broken")
    with pytest.raises(PluginError, match="no plugin 'nope'.*installed: .*good"):
        load(GROUP_EXPORTERS, "nope")


def test_loading_one_plugin_imports_no_other():
    # A process recording a simulated glove never loads gRPC's runtime for the network sources
    # registered beside it (fresh interpreter: this one may have imported grpc already).
    code = "import sys; from fsglove_sdk.registry import load; load('fsglove.sources', 'sim'); print('grpc' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.strip() == "False"


def test_unknown_group_is_refused():
    with pytest.raises(ValueError, match="unknown plugin group"):
        discover("fsglove.nonsense")
    with pytest.raises(ValueError, match="unknown plugin group"):
        load("fsglove.nonsense", "x")


@pytest.mark.parametrize(
    ("declared", "ok"), [("1.0", True), ("1.1", False), ("2.0", False), ("0.9", False), ("x", False)]
)
def test_api_version_check(declared, ok):
    assert (check_api_version(declared, "1.0") == "") is ok


def test_plugins_command_lists_errors(plugin_dists, capsys):
    rc = main(["plugins", "--group", GROUP_EXPORTERS])
    out = capsys.readouterr().out
    assert rc == 1
    assert "good-exporter" in out and "needs libfoo" in out


def test_every_shipped_plugin_loads():
    infos = discover()
    broken = {i.name: i.error for i in infos if not i.ok}
    assert not broken
    by_group = {}
    for info in infos:
        by_group.setdefault(info.group, set()).add(info.name)
    assert {"sim", "serial", "grpc", "fsglove-v0", "replay"} <= by_group["fsglove.sources"]
    assert {"natnet", "udp-json", "sim", "replay"} <= by_group["fsglove.trackers"]
    assert {"mcap", "bvh", "openvr"} <= by_group["fsglove.exporters"]
    assert {"mink"} <= by_group["fsglove.retargeters"]
