# Set-up is part of every target: a fresh machine needs nothing but Python 3.11.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export BLENDER_USER_RESOURCES ?= $(CURDIR)/.venv/blender-user
export MESA_SHADER_CACHE_DIR ?= $(CURDIR)/.venv/mesa-cache

.PHONY: setup demo test test-quick bench bench-select clean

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

# The generator's tests again on Blender 4.5 LTS (the add-on declares 4.2+; 5.0 changed the compositor and more).
VENV45 := .venv45
$(VENV45)/bin/python:
	$(PY) -m venv $(VENV45)
	$(VENV45)/bin/pip install --quiet bpy==4.5.17 numpy==1.26.4 opencv-python-headless==4.11.0.86 av==18.1.1 pytest==9.2.0
	$(VENV45)/bin/pip install --quiet --no-deps -e .

test-blender45: $(VENV45)/bin/python
	$(VENV45)/bin/python -m pytest -q tests/synth

bench: setup
	$(BIN)/python bench/bench_synth.py

bench-select: setup
	$(BIN)/python bench/bench_select.py

clean:
	rm -rf $(VENV) $(VENV45) out dist *.egg-info
