# Markerless Mocap — developer entry points.
#
#   make test         create .venv if needed, install Mesa/EGL when missing, run the whole suite
#   make demo         run the demo pipeline into out/
#   make build        bundle scipy/opencv wheels and write the extension zips into dist/
#   make test-compat  the install/enable smoke test under bpy 4.2 LTS (.venv42; slow, not in CI)
#   make bench        run every bench/*.py
#   make sample-rig   rebuild sample_rigs/ from the MakeHuman assets
#   make clean        remove build outputs (keeps the venvs and the wheel cache; see distclean)

SHELL := /bin/bash
.DEFAULT_GOAL := test

VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.stamp-requirements
VENV42  := .venv42
VPY42   := $(VENV42)/bin/python
STAMP42 := $(VENV42)/.stamp-requirements

# Python 3.11 is what Blender 4.2-5.0 and the bpy wheels use. Override with `make PYTHON=/path/python3.11`.
PYTHON ?= python3.11

# Mesa / EGL (and the X client libraries the bpy module links against) for headless GPU drawing.
GL_PKGS := libegl1 libgl1 libgl1-mesa-dri libegl-mesa0 libglx-mesa0 libgbm1 \
           libx11-6 libxext6 libxrender1 libxfixes3 libxi6 libxxf86vm1 libxkbcommon0 libsm6 libice6

BLENDER_EXT = $(VPY) tools/bpy_paths.py blender_ext
VALID_TAGS  = $(VPY) tools/bpy_paths.py tags

.PHONY: venv venv42 test test-compat gl-deps demo bench build wheels wheels-linux validate sample-rig clean distclean

# ---------------------------------------------------------------------------------------------------
# Environments. The stamp file makes `make venv` idempotent: pip only runs again when the
# requirements file changes (or the venv is missing / not Python 3.11).

# $(call make_venv,DIR,STAMP,PIP-ARGS)
define make_venv
	@start=$$(date +%s); \
	py="$(PYTHON)"; \
	if ! command -v "$$py" >/dev/null 2>&1; then \
	  for c in $$HOME/.pyenv/versions/3.11*/bin/python3.11 /usr/local/bin/python3.11 /usr/bin/python3.11; do \
	    if [ -x "$$c" ]; then py="$$c"; break; fi; \
	  done; \
	fi; \
	if ! "$$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then \
	  echo "error: Python 3.11 not found (tried '$(PYTHON)'); install it or run 'make PYTHON=/path/to/python3.11'" >&2; \
	  exit 1; \
	fi; \
	if ! $(1)/bin/python -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then \
	  echo "venv: creating $(1) with $$py"; \
	  rm -rf $(1) && "$$py" -m venv $(1) || exit 1; \
	fi; \
	$(1)/bin/python -m pip install --disable-pip-version-check -q $(3) || exit 1; \
	touch $(2); \
	echo "venv: $(1) ready in $$(( $$(date +%s) - start )) s"
endef

venv: $(STAMP)

$(STAMP): requirements.txt
	$(call make_venv,$(VENV),$(STAMP),-r requirements.txt)

# bpy 4.2 LTS + the numpy Blender 4.2 ships; no scipy/opencv (they must come from the zip's wheels).
venv42: $(STAMP42)

$(STAMP42): requirements-bpy42.txt
	$(call make_venv,$(VENV42),$(STAMP42),-r requirements-bpy42.txt)

# ---------------------------------------------------------------------------------------------------
# Tests

gl-deps:
	@if ! command -v dpkg >/dev/null 2>&1; then \
	  echo "gl-deps: no dpkg here; make sure Mesa's EGL (llvmpipe) is installed"; exit 0; \
	fi; \
	missing=""; \
	for p in $(GL_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then \
	  echo "gl-deps: Mesa/EGL packages present"; \
	elif [ "$$(id -u)" != 0 ]; then \
	  echo "gl-deps: missing:$$missing -- not root, so not installing (sudo apt-get install$$missing)"; \
	else \
	  echo "gl-deps: installing$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	fi

# The linux wheels are fetched (cached) so the install test can also install the zip with its
# bundled wheels; without network that one test skips and says so.
test: venv gl-deps wheels-linux
	$(VPY) -m pytest tests -q

wheels-linux: venv
	@$(VPY) tools/fetch_wheels.py --platform linux-x64 --download-only >/dev/null \
	  || echo "wheels-linux: could not fetch the linux wheels; the bundled-wheel install tests will skip"

# Not part of `make test` (creating .venv42 downloads another ~350 MB bpy wheel).
test-compat: venv venv42 gl-deps wheels-linux
	MOCAP_COMPAT_PYTHON=$(abspath $(VPY42)) $(VPY) -m pytest tests/blender/test_install.py -q -k "bpy42"

# ---------------------------------------------------------------------------------------------------
# Product

demo: venv gl-deps
	$(VPY) mocap_addon/blender/batch.py demo --out out

bench: venv gl-deps
	@set -e; for f in bench/*.py; do \
	  [ -e "$$f" ] || { echo "bench: no bench/*.py yet"; break; }; \
	  echo "== $$f"; $(VPY) "$$f"; \
	done

# Download (cached in wheels/) the scipy and opencv wheels for every platform and list them in the manifest.
wheels: venv
	$(VPY) tools/fetch_wheels.py

validate: venv
	$(VPY) "$$($(BLENDER_EXT))" validate --valid-tags "$$($(VALID_TAGS))" .

build: wheels
	@mkdir -p dist
	$(VPY) "$$($(BLENDER_EXT))" build --valid-tags "$$($(VALID_TAGS))" --split-platforms --source-dir . --output-dir dist
	@ls -l dist/*.zip

sample-rig: venv
	$(VPY) tools/build_sample_rig.py

clean:
	rm -rf dist build out artifacts .pytest_cache
	find . -path ./$(VENV) -prune -o -path ./$(VENV42) -prune -o -name __pycache__ -type d -print0 | xargs -0 rm -rf

distclean: clean
	rm -rf $(VENV) $(VENV42) wheels
