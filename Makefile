# Soft wearable controller: board firmware, host supervisor, emulator.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
PORT    ?= /dev/ttyACM0

.PHONY: setup test lint check-device demo flash bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(VPY) -m ruff check .
	$(VPY) -m ruff format --check .

check-device: $(STAMP)
	$(VPY) tools/check_device.py all

test: $(STAMP) lint check-device
	$(VPY) -m pytest -q

demo: $(STAMP)
	$(VPY) -m host demo

flash: $(STAMP)
	$(VPY) -m host flash --port $(PORT)

bench: $(STAMP)
	$(VPY) bench/bench_codec.py

clean:
	rm -rf $(VENV) build .pytest_cache .mypy_cache .ruff_cache
