# The two commands: `make demo` and `make test`. Each sets up .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# uv installs the pinned set in parallel (about 40 s on a fresh clone, against 2 min for pip);
# pip's find-links (where this machine keeps its CPU-only torch wheel) is passed on to it.
UV_INSTALL := $(VENV)/bin/uv pip install --quiet --python $(PY) --constraint constraints.txt $(if $(PIP_FIND_LINKS),--find-links $(PIP_FIND_LINKS))

.PHONY: demo test test-serial test-slow bench docs install proto clean

$(STAMP): pyproject.toml constraints.txt plugins/trackers/pyproject.toml plugins/exporters/pyproject.toml plugins/retarget/pyproject.toml plugins/leap_hardware/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --constraint constraints.txt uv
	$(UV_INSTALL) --compile-bytecode torch==2.13.0 -e '.[pc,dev,viewer,batch]' -e plugins/trackers -e 'plugins/exporters[test]' -e plugins/retarget -e plugins/leap_hardware
	$(UV_INSTALL) --no-deps anny
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/fsglove demo

# Two pytest workers (whole test files each; the tests hold their contracts under load) and one
# torch/BLAS thread per process: the suite's small problems run faster that way on 2 cores.
test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n 2 --dist loadfile

# The same suite in one process (twice as long on 2 cores).
test-serial: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q

# The browser test drives the Debian chromium package (never a downloaded browser); the BVH test
# imports into the Debian blender package.
test-slow: $(STAMP)
	test -x /usr/bin/chromium -a -x /usr/bin/blender || (apt-get update && apt-get install -y chromium && apt-get install -y --no-install-recommends blender)
	$(UV_INSTALL) -e '.[browser-test]'
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -m slow

# bench_serve_cost counts instructions with valgrind callgrind (the Debian package).
bench: $(STAMP)
	@test -x /usr/bin/valgrind || (apt-get update && apt-get install -y valgrind)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# docs/cli.md is generated from the CLI's own parser; tests/test_cli_reference.py checks it.
docs: $(STAMP)
	$(PY) -m fsglove_sdk.cli.reference docs/cli.md

# Generated gRPC code, committed. protoc writes absolute imports ("from fsglove.v1
# import glove_pb2"); the sed step turns them into package-relative ones so the
# modules import from inside fsglove_sdk.transport._gen without sys.path changes.
PROTO_OUT ?= fsglove_sdk/transport/_gen
PROTOS := proto/fsglove/v1/glove.proto proto/fsglove_v0/imu_packet.proto

proto:
	mkdir -p $(PROTO_OUT)
	$(PY) -m grpc_tools.protoc -Iproto --python_out=$(PROTO_OUT) --pyi_out=$(PROTO_OUT) --grpc_python_out=$(PROTO_OUT) $(PROTOS)
	sed -i -E 's/^from (fsglove\.v1|fsglove_v0) import /from . import /' $(PROTO_OUT)/fsglove/v1/*_pb2*.py $(PROTO_OUT)/fsglove_v0/*_pb2*.py
	touch $(PROTO_OUT)/__init__.py $(PROTO_OUT)/fsglove/__init__.py $(PROTO_OUT)/fsglove/v1/__init__.py $(PROTO_OUT)/fsglove_v0/__init__.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
