# Two entry points, each doing all of its own set-up on a fresh machine:
#   make run    the main job on the sim twin (campaign with a hidden effect -> workbench loop)
#   make test   every test
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
SOURCES := $(shell find src -name '*.py' -o -name '*.xml' -o -name '*.yaml' -o -name 'setup.cfg' | grep -v /build/)

.PHONY: setup build run test test-full lint bench bags clean chromium

$(VENV)/.installed: requirements.txt
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 2; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade "pip==26.3" || true
	$(PY) -m pip install -q -r requirements.txt
	touch $@

install/.built: $(VENV)/.installed $(SOURCES)
	colcon --log-base log build --base-paths src --build-base build --install-base install >/dev/null
	$(PY) -m pip install -q --no-deps --no-build-isolation -e src/mr_strut_model -e src/mr_strut_hw -e src/mr_strut_controller
	@# byte-compiled now, so that `python -m` does not compile its module while Ctrl-C has no handler yet
	$(PY) -m compileall -q src/mr_strut_model/mr_strut_model src/mr_strut_hw/mr_strut_hw src/mr_strut_controller/mr_strut_controller >/dev/null
	touch $@

setup: $(VENV)/.installed
build: install/.built

run: build
	$(VENV)/bin/mr-strut demo $(ARGS)

# `make test` is what CI runs (under 8 minutes on 2 cores); tests marked `full` are the long
# diagnosis sweeps over many campaigns and layouts, run by `make test-full`.  Both run two pytest
# workers (one test file each at a time), each simulating in one thread (MR_STRUT_WORKERS=1), so
# the rig's timing tests in one worker keep a core while the other fits.  The hw node's 10 kHz
# acquisition-rate checks and the replay-through-observer test run alone afterwards: beside a fit
# they measure the machine, not the nodes.
REALTIME_TESTS := tests/test_hw_lifecycle.py tests/test_replay.py
test: build chromium
	MR_STRUT_WORKERS=1 $(PY) -m pytest -q -rR -p no:cacheprovider --durations=10 -n 2 --dist loadfile -m "not full" \
		$(addprefix --ignore=,$(REALTIME_TESTS)) tests
	$(PY) -m pytest -q -rR -p no:cacheprovider -m "not full" $(REALTIME_TESTS)

# headless Chromium (Debian's package) for the report's browser test, installed when missing
chromium:
	@bash .ci/ensure_chromium

test-full: build
	MR_STRUT_WORKERS=1 $(PY) -m pytest -q -rR -p no:cacheprovider --durations=20 -n 2 --dist loadfile \
		$(addprefix --ignore=,$(REALTIME_TESTS)) tests
	$(PY) -m pytest -q -rR -p no:cacheprovider $(REALTIME_TESTS)

lint: build
	$(VENV)/bin/ruff check src tests bench

bench: build
	$(PY) bench/run_all.py

bags: build
	$(PY) -m mr_strut_hw.campaign --reference --out bags --force

clean:
	rm -rf build install log
