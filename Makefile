# Two commands do all the set-up: `make run` and `make test`.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
# `make run` installs what it runs; the test tools (extra "test") only for test and lint.
STAMP_RUN  := $(VENV)/.installed-run
STAMP_TEST := $(VENV)/.installed-test
CHROMIUM ?= /usr/bin/chromium
PORT    ?= 8080
# The simulated rig with its IMU read through the BNO055 emulator and the real driver (so the
# IMU wizard has a chip to calibrate); SOURCE=sim for the simulator alone.
SOURCE  ?= sim-uart

.PHONY: run test lint bench clean chromium

$(BIN)/python:
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) (Python 3.11)"; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP_RUN): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $(STAMP_RUN)

$(STAMP_TEST): $(STAMP_RUN)
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP_TEST)

run: $(STAMP_RUN)
	$(BIN)/seapose serve --source $(SOURCE) --host 0.0.0.0 --port $(PORT)

# Debian's chromium for the browser tests (CI runs as root; nothing is downloaded by Playwright).
chromium:
	@if [ ! -x $(CHROMIUM) ]; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
		else echo "chromium missing: sudo apt-get install chromium (browser tests will be skipped)"; fi; \
	fi

test: $(STAMP_TEST) chromium
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q

lint: $(STAMP_TEST)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

bench: $(STAMP_RUN)
	$(BIN)/seapose bench --json

clean:
	rm -rf $(VENV) build *.egg-info
