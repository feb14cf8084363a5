# fasmc-hil: every entry point a person or CI needs. `make run` needs no root and no CAN hardware;
# `make test` installs what the tests need (Debian packages, as root) and runs the whole suite.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_FLAGS ?= -q -rs
VCAN_OUT ?= build/vcan-vm
export VM_KROOT ?= /opt/vcan-kernel

.PHONY: venv run paper test test-host test-vcan system-deps bench clean

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $@

venv: $(VENV)/.installed

## The main job on the embedded default (no hardware, no root).
run: venv
	$(VENV)/bin/fasmc-hil paper --out reports/paper

paper: venv
	$(VENV)/bin/fasmc-hil paper --out reports/paper

## Debian packages the tests need: can-utils, the vcan VM (qemu, busybox, a CAN-capable kernel), chromium.
system-deps:
	bash tools/install-system-deps.sh

test: system-deps venv test-host test-vcan

test-host: venv
	$(PY) -m pytest $(PYTEST_FLAGS) -m "not vcan"

## Cross-process tests on a real SocketCAN vcan0: natively when this kernel has one, else inside the VM.
test-vcan: venv
	bash tools/run-vcan-tests.sh

bench: venv
	$(PY) bench/bench_simulation.py

clean:
	rm -rf build reports runs
