# The README's commands. `make test` works on a fresh Debian/Ubuntu machine:
# it installs what is missing, builds the firmware and the simavr harness, and
# runs every test.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
APT_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libsimavrparts1 g++ make chromium
PYTEST_ARGS ?=

.PHONY: all deps apt venv firmware firmware-pio harness lint test test-firmware test-python test-load bench-quick demo bench clean

all: firmware harness

apt:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing apt packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	$(PY) -m tests.architecture.package_tree > /dev/null  # build/typecheck: how mypy and editors see cellbot
	touch $@

venv: $(VENV)/.installed

deps: apt venv

firmware: apt
	$(MAKE) -C firmware/arduino_mega

# The lab's build command, offline: platformio.ini validated and built with Debian's avr-gcc
# (firmware/arduino_mega/Makefile `pio`); its ELF must match the Makefile's within 1 %.
firmware-pio: deps firmware
	$(MAKE) -C firmware/arduino_mega pio PIO=$(abspath $(VENV))/bin/pio

harness: apt
	$(MAKE) -C sim/avr

test-firmware: apt
	$(MAKE) -C firmware/arduino_mega test

test-python: deps firmware firmware-pio harness
	$(PY) -m pytest $(PYTEST_ARGS)

# The real-time live-stack tests (marked `realtime`) beside LOAD_PROCESSES busy processes, as on a
# loaded lab PC or a shared CI runner (.ci/run-load). Kept out of `make test`: it would take it near 20 min.
LOAD_PROCESSES ?= 2
test-load: deps firmware harness
	@busy=""; for i in $$(seq $(LOAD_PROCESSES)); do $(PY) -c 'while True: pass' & busy="$$busy $$!"; done; \
	trap "kill $$busy" EXIT; echo "$(LOAD_PROCESSES) busy processes:$$busy"; \
	$(PY) -m pytest -m realtime $(PYTEST_ARGS)

# The benchmark suite must complete (nothing asserted; figures in `make bench`). It runs
# before pytest so that pytest's summary is the last thing `make test` prints.
bench-quick: deps firmware harness
	$(VENV)/bin/cellbot bench --quick > /dev/null 2>&1 || $(VENV)/bin/cellbot bench --quick

# The house's rules: ruff's lint and format, and mypy's type check (pyproject.toml [tool.ruff],
# [tool.mypy]); mypy reads the package cellbot through the link tree build/typecheck.
lint: deps
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m tests.architecture.package_tree > /dev/null
	$(VENV)/bin/mypy

test: deps lint firmware firmware-pio harness test-firmware bench-quick test-python

demo: deps firmware harness
	$(VENV)/bin/cellbot demo --force $(ARGS)

bench: deps firmware harness
	$(VENV)/bin/cellbot bench $(ARGS)

clean:
	$(MAKE) -C firmware/arduino_mega clean
	$(MAKE) -C sim/avr clean
