# Set-up is part of every target: a fresh machine needs nothing but Python 3.11.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export BLENDER_USER_RESOURCES ?= $(CURDIR)/.venv/blender-user
export MESA_SHADER_CACHE_DIR ?= $(CURDIR)/.venv/mesa-cache

.PHONY: setup demo test test-quick test-blender42 test-blender45 test-real-blender bench bench-select bench-reconstruct bench-import bench-map bench-run \
	addon wheels clean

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

# The generator's and the Blender layer's tests again on the LTS releases, each in its own venv (.venv42,
# .venv45): 4.2, the oldest the add-on declares (blender_manifest.toml), and 4.5 (5.0 changed the compositor
# and more). test-blender42 runs them on bpy 4.2.23, test-blender45 on 4.5.17.
BPY_42 := 4.2.23
BPY_45 := 4.5.17
LTS_PYTHONS := .venv42/bin/python .venv45/bin/python

$(LTS_PYTHONS): .venv%/bin/python:
	$(PY) -m venv .venv$*
	.venv$*/bin/pip install --quiet bpy==$(BPY_$*) numpy==1.26.4 opencv-python-headless==4.11.0.86 av==18.1.1 \
		pytest==9.2.0
	.venv$*/bin/pip install --quiet --no-deps -e .

test-blender42 test-blender45: test-blender%: .venv%/bin/python
	.venv$*/bin/python -m pytest -q tests/synth tests/blender

# Debian trixie's own Blender 4.3.2 (a distribution build: no OpenImageIO module, no OpenImageDenoise) in a
# debootstrap root kept in CIPHER_TRIXIE_ROOT (default ~/.cache/cipher-trixie, 2.4 GB, built on the first run):
# the README's blender commands against the bpy module, the extension's zip installed and every operator run,
# the panel drawn under Xvfb (screenshots in out/real-blender). As root; the network on the first run.
test-real-blender: setup
	.ci/real-blender

bench: setup
	$(BIN)/python bench/bench_synth.py

bench-select: setup
	$(BIN)/python bench/bench_select.py

bench-reconstruct: setup
	$(BIN)/python bench/bench_reconstruct.py

bench-import: setup
	$(BIN)/python bench/bench_import.py

bench-map: setup
	$(BIN)/python bench/bench_map.py

bench-run: setup
	$(BIN)/python bench/bench_run.py

# The extension zips, one a platform (dist/cipher-<version>-<platform>.zip, platform as linux_x64), each with
# its OpenCV wheel and pycolmap's wheels, built (--split-platforms) and validated by Blender's own extension
# builder (the one inside the bpy wheel, so no Blender executable is needed; 4.2's has the same options).
# ADDON_PYTHON: any Python with bpy (the tests pass their own); ADDON_DIST: where the zips go.
ADDON_PYTHON ?= $(BIN)/python
ADDON_DIST ?= dist
ADDON_VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)
OPENCV := opencv-python-headless==4.11.0.86
# pip platform tags for the manifest's platforms: linux-x64 windows-x64 macos-arm64 macos-x64 (OpenCV's wheels are
# abi3: one serves every Python).
WHEEL_PLATFORMS := manylinux2014_x86_64 win_amd64 macosx_13_0_arm64 macosx_13_0_x86_64
# The map's bundle adjuster, the version pyproject.toml pins. Its wheels are built per Python version: 3.11 for
# Blender 4.2-5.0's own builds, 3.13 for Debian trixie's 4.3 and Blenders built on 3.13; Blender installs the
# one of its Python. No macOS x64 wheel exists for this version: that zip has none, and Map Culvert says so.
PYCOLMAP := $(shell sed -n 's/^ *"\(pycolmap==[^"]*\)".*/\1/p' pyproject.toml)
PYCOLMAP_PLATFORMS := manylinux_2_28_x86_64 win_amd64 macosx_14_0_arm64
PYCOLMAP_PYTHONS := 3.11 3.13
ADDON_PLATFORMS := $(shell sed -n 's/^platforms = \[\(.*\)\]/\1/p' blender_manifest.toml | tr -d '",' | tr - _)
FIND_BUILDER := import glob, importlib.util as u; \
	print(glob.glob(u.find_spec('bpy').submodule_search_locations[0] + '/*/scripts/addons_core/bl_pkg/cli/blender_ext.py')[0])

WHEELS_STAMP := wheels/.downloaded-$(subst ==,-,$(OPENCV))-$(subst ==,-,$(PYCOLMAP))

wheels: $(WHEELS_STAMP)

$(WHEELS_STAMP): | $(if $(filter $(BIN)/python,$(ADDON_PYTHON)),setup)
	for p in $(WHEEL_PLATFORMS); do \
		$(ADDON_PYTHON) -m pip download --quiet --only-binary=:all: --no-deps --platform $$p \
			--python-version 3.11 -d wheels $(OPENCV) || exit 1; \
	done
	for p in $(PYCOLMAP_PLATFORMS); do for v in $(PYCOLMAP_PYTHONS); do \
		$(ADDON_PYTHON) -m pip download --quiet --only-binary=:all: --no-deps --platform $$p \
			--python-version $$v -d wheels $(PYCOLMAP) || exit 1; \
	done; done
	touch $@

# What the extension holds (built from a copy of these, so that whatever else lies in the checkout, such as the
# README's outputs, stays out of the zips; the manifest's paths_exclude_pattern still drops caches).
ADDON_FILES := __init__.py blender_manifest.toml README.md assets cipher_addon synth experiments wheels

addon: $(WHEELS_STAMP)
	mkdir -p $(ADDON_DIST)
	stage=$$(mktemp -d) && trap 'rm -rf "$$stage"' EXIT && cp -r $(ADDON_FILES) "$$stage" && \
	builder=$$($(ADDON_PYTHON) -c "$(FIND_BUILDER)") && \
		$(ADDON_PYTHON) $$builder build --split-platforms --source-dir "$$stage" --output-dir $(ADDON_DIST) && \
		for platform in $(ADDON_PLATFORMS); do \
			$(ADDON_PYTHON) $$builder validate $(ADDON_DIST)/cipher-$(ADDON_VERSION)-$$platform.zip || exit 1; \
		done

clean:
	rm -rf $(VENV) .venv42 .venv45 out dist wheels *.egg-info
