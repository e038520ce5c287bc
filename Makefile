# Soft wearable controller: board firmware, host supervisor, emulator.
# `make demo` runs the paper's targets on the emulated board; `make test` runs every test.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
PORT    ?= /dev/ttyACM0

.PHONY: setup test lint typecheck check-device demo emulate flash flash-py bench soak clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# rp2040js for the emulated chip (host/chip), as tools/rp2040/package-lock.json pins it
RP2040  := tools/rp2040/node_modules/.installed
$(RP2040): tools/rp2040/package-lock.json
	npm ci --prefix tools/rp2040 --no-audit --no-fund --loglevel=error
	touch $(RP2040)

setup: $(STAMP) $(RP2040)
	$(VPY) tools/check_device.py setup

lint: $(STAMP)
	$(VPY) -m ruff check .
	$(VPY) -m ruff format --check .
	$(VENV)/bin/lint-imports --no-cache

typecheck: $(STAMP)
	$(VPY) -m mypy

# mpy-cross on every board file, mypy against the rp2 stubs, the runner under MicroPython
check-device: $(STAMP)
	$(VPY) tools/check_device.py all

# CPU-bound tests on several processes, then the wall-clock ones on two: two boards and
# hosts at most at once, as the fault suite runs its own (tests/conftest.py)
test: $(STAMP) $(RP2040) lint typecheck check-device
	$(VPY) -m pytest -q -n auto --maxprocesses 4 -m 'not realtime'
	$(VPY) -m pytest -q -n 2 -m realtime

demo: $(STAMP)
	$(VPY) -m host demo

emulate: $(STAMP)
	$(VPY) -m host emulate --trace build/emulator-trace.csv

flash: $(STAMP)
	$(VPY) -m host flash --port $(PORT)

flash-py: $(STAMP)
	$(VPY) -m host flash --port $(PORT) --py

bench: $(STAMP) $(RP2040)
	$(VPY) bench/bench_codec.py
	$(VPY) bench/bench_angles.py
	$(VPY) bench/bench_tick.py
	$(VPY) bench/bench_emulator.py
	$(VPY) bench/latency_sweep.py
	$(VPY) bench/bench_lockstep.py
	$(VPY) bench/bench_runlog.py
	$(VPY) bench/bench_startup.py
	$(VPY) bench/bench_rp2040.py

# the fault suite, long form: 5 repetitions, 1,000,000 fuzzed frames (build/faults/reliability.md)
soak: $(STAMP)
	$(VPY) -m host faults --out build/faults

clean:
	rm -rf $(VENV) build .pytest_cache .mypy_cache .ruff_cache tools/micropython/node_modules tools/rp2040/node_modules
