# Set-up is part of every target: a fresh machine needs nothing but Python 3.11.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export BLENDER_USER_RESOURCES ?= $(CURDIR)/.venv/blender-user
export MESA_SHADER_CACHE_DIR ?= $(CURDIR)/.venv/mesa-cache

.PHONY: setup demo test test-quick bench clean

$(BIN)/cipher: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# bpy, numpy and OpenCV in one call so pip keeps numpy below 2 (see the README).
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

setup: $(BIN)/cipher

demo: setup
	$(BIN)/cipher demo --out out/demo

test: setup
	$(BIN)/python -m pytest -q

test-quick: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/python bench/bench_synth.py

clean:
	rm -rf $(VENV) out dist *.egg-info
