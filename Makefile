# Everything needed on a fresh machine: `make run` (the main job) and `make test` (the suite).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-vcan setup bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

## The paper's scenarios as a full HIL run over the best available bus, with the report.
run: $(STAMP)
	$(BIN)/hil run-all --out out/run

## The test suite; bus tests run in a private network namespace where there is no vcan0.
test: $(STAMP)
	tools/run-tests.sh

## The bus tests on a real SocketCAN vcan0 in a QEMU guest (Debian's kernel; installs its Debian packages).
test-vcan: $(STAMP)
	tools/vcan-vm/test-vcan.sh

bench: $(STAMP)
	$(BIN)/python tools/bench_plant.py
	$(BIN)/python tools/bench_rt.py

clean:
	rm -rf out .pytest_cache
	find hil -name "*.nb[ic]" -delete  # numba caches: stale when a kernel's callee changes
