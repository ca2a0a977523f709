"""The committed generated gRPC code matches what ``make proto`` produces from the .proto files."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "fsglove_sdk" / "transport" / "_gen"


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_generated_code_is_not_stale(tmp_path):
    pytest.importorskip("grpc_tools")
    r = subprocess.run(
        ["make", "-s", "proto", f"PROTO_OUT={tmp_path}", f"PY={sys.executable}"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    fresh = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(p.relative_to(GEN) for p in GEN.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    assert fresh == committed
    stale = [str(p) for p in fresh if (tmp_path / p).read_bytes() != (GEN / p).read_bytes()]
    assert not stale, f"generated code is stale, run 'make proto': {stale}"


def test_generated_modules_import_inside_the_package(tmp_path):
    code = (
        "import sys\n"
        "from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2, glove_pb2_grpc\n"
        "from fsglove_sdk.transport._gen.fsglove_v0 import imu_packet_pb2_grpc\n"
        "assert glove_pb2.DESCRIPTOR.package == 'fsglove.v1'\n"
        "top = sorted(m for m in sys.modules if m.split('.')[0] in ('fsglove', 'fsglove_v0'))\n"
        "sys.exit(f'absolute imports of {top}' if top else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
