# SLIM Surfaces: setup, build and tests. Every target sets up what it needs
# and is idempotent (stamp files), so `make test` and `make demo` work on a
# fresh Debian 12 machine as root and are quick the second time.
# See docs/DEVELOPING.md.

SHELL := /bin/bash
.DEFAULT_GOAL := test

VENV := .venv
VENV42 := .venv42
VENV45 := .venv45
CHROOT_DIR := .cache/trixie
SID_CHROOT_DIR := .cache/sid
PYTEST_ARGS ?= -rfEs
# Test processes (pytest-xdist): one per core, at most 4 (each Blender run
# takes about a core and up to 1.5 GB). PYTEST_WORKERS=0 runs in one process.
PYTEST_WORKERS ?= auto

EXTENSION_ID := slim_surfaces
VERSION := $(shell sed -n 's/^version *= *"\(.*\)"/\1/p' blender_manifest.toml)
ZIP := dist/$(EXTENSION_ID)-$(VERSION).zip
TRIMESH_VERSION := 5.2.5
TRIMESH_WHEEL := wheels/trimesh-$(TRIMESH_VERSION)-py3-none-any.whl

# What bpy needs to import and to draw headless (Mesa's EGL and llvmpipe).
SYSTEM_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglx-mesa0 \
	libx11-6 libxext6 libxi6 libxxf86vm1 libxfixes3 libxrender1 libsm6 libxkbcommon0

# Blender's extension tool and tag list ship inside the bpy wheel; the
# version folder (5.0, ...) is found at run time, after the venv exists.
BPY_SCRIPTS = $(firstword $(wildcard $(VENV)/lib/python3.11/site-packages/bpy/*/scripts))
BLENDER_EXT = $(VENV)/bin/python $(BPY_SCRIPTS)/addons_core/bl_pkg/cli/blender_ext.py
VALID_TAGS = $(BPY_SCRIPTS)/modules/_bpy_internal/extensions/tags.py

# The files that go into the zip (see [build] in blender_manifest.toml).
EXTENSION_SOURCES := blender_manifest.toml __init__.py \
	$(shell find slim_addon gpu_shaders ! -path '*/__pycache__*' ! -name '*.pyc' ! -path 'slim_addon/cli*' ! -name __main__.py 2>/dev/null)

# What Open3D's wheel links against beyond SYSTEM_PACKAGES (bench only).
BENCH_PACKAGES := libusb-1.0-0 libudev1 libgomp1

.PHONY: test demo bench bench-lod bench-lod-cost gpu-accuracy screenshots stability fuzz venv venv42 venv45 wheels validate extension gui-env sid-env test-gui-env version-matrix clean distclean

venv: $(VENV)/.installed
venv42: $(VENV42)/.installed
venv45: $(VENV45)/.installed
wheels: $(TRIMESH_WHEEL)
extension: $(ZIP)

# One venv with bpy and the project installed editable: $(1) its folder,
# $(2) its requirements file. .venv (bpy 5.0.1) runs pytest and the tools.
define bpy_venv
$(1)/.installed: $(2) pyproject.toml tools/setup_venv.sh tools/install_system_deps.sh
	tools/install_system_deps.sh $$(SYSTEM_PACKAGES)
	tools/setup_venv.sh $(1) $(2)
	$(1)/bin/python -m pip install --disable-pip-version-check -q -e .
	$(1)/bin/python -c "import bpy, slim_addon, slim_verify; print('bpy', bpy.app.version_string, 'imports')"
	touch $$@
endef
$(eval $(call bpy_venv,$(VENV),requirements-dev.txt))
$(VENV)/.installed: requirements-cluster.txt  # included by requirements-dev.txt: Dask, laspy (CLI extras)
$(eval $(call bpy_venv,$(VENV42),requirements-bpy42.txt))
$(eval $(call bpy_venv,$(VENV45),requirements-bpy45.txt))

# Pure-Python wheel bundled in the extension (numpy is Blender's own).
$(TRIMESH_WHEEL): | $(VENV)/.installed
	$(VENV)/bin/python -m pip download -q trimesh==$(TRIMESH_VERSION) --no-deps --only-binary=:all: -d wheels/
	test -f $@

validate: $(VENV)/.installed $(TRIMESH_WHEEL)
	$(BLENDER_EXT) validate --valid-tags $(VALID_TAGS) .

# Built under a temporary name so an interrupted build never looks finished.
$(ZIP): $(EXTENSION_SOURCES) $(TRIMESH_WHEEL) | $(VENV)/.installed
	$(BLENDER_EXT) validate --valid-tags $(VALID_TAGS) .
	mkdir -p dist
	rm -f dist/.partial.zip
	$(BLENDER_EXT) build --valid-tags $(VALID_TAGS) --source-dir . --output-filepath dist/.partial.zip
	mv dist/.partial.zip $@

# Debian chroots with a real `blender` binary, Xvfb and ImageMagick, for the
# blender_binary tests: trixie's Blender 4.3 (about 2 minutes and 1.8 GB,
# once) and sid's Blender 5.2 LTS with Mesa's Vulkan drivers (a few minutes
# and about 1.4 GB, once). Both are cached under .cache/ with a stamp.
gui-env:
	tools/make_trixie_chroot.sh $(CHROOT_DIR)

sid-env:
	tools/make_sid_chroot.sh $(SID_CHROOT_DIR)

# `make test` builds the chroots when it can (root); elsewhere their tests skip.
test-gui-env:
	@if [ "$$(id -u)" -eq 0 ]; then tools/make_trixie_chroot.sh $(CHROOT_DIR) && tools/make_sid_chroot.sh $(SID_CHROOT_DIR); \
	else echo "make test: not root, no Blender 4.3 or 5.2 chroot; the blender_binary tests will skip" >&2; fi

# pytest's exit code 5 (no test collected) is a failure here, never a pass.
# Its results go to out/test-results.xml too: `make version-matrix` reads them.
test: $(VENV)/.installed $(VENV42)/.installed $(VENV45)/.installed $(ZIP) test-gui-env
	@mkdir -p out; status=0; $(VENV)/bin/python -m pytest tests -n $(PYTEST_WORKERS) --maxprocesses 4 --dist worksteal $(PYTEST_ARGS) --junitxml=out/test-results.xml || status=$$?; \
	if [ $$status -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; \
	exit $$status

# The README's table of tested Blender versions and GPU backends, rewritten
# from the last `make test` run's results (out/test-results.xml); without
# them it runs the lanes' tests itself (tests/test_versions.py,
# test_blender_gui.py, test_blender_runner.py; tools/version_matrix.py).
version-matrix: $(VENV)/.installed $(VENV42)/.installed $(VENV45)/.installed $(ZIP) test-gui-env
	if [ -f out/test-results.xml ]; then \
	  PYTHONPATH=. $(VENV)/bin/python tools/version_matrix.py --junit out/test-results.xml --write README.md; \
	else PYTHONPATH=. $(VENV)/bin/python tools/version_matrix.py --write README.md; fi

demo: $(VENV)/.installed
	$(VENV)/bin/python -m slim_addon demo out/demo

# The stability table, docs/STABILITY.md's generated block: every stage,
# the GPU one on this machine's GPU (llvmpipe here), rewritten in place
# (atomically) even when a case fails, which then fails the target. See
# slim_verify/stability/. Not part of `make test` (the tests run the cases).
stability: $(VENV)/.installed
	$(VENV)/bin/python -m slim_addon stability --write docs/STABILITY.md

# The 100,000-case fuzz run of the readers; its summary is docs/STABILITY.md's
# second generated block (about 10 minutes on 2 cores; tests/test_fuzz.py
# runs 4000 cases). A reader bug or a wrong error fails the target.
fuzz: $(VENV)/.installed
	$(VENV)/bin/python -m slim_verify.fuzz --cases 100000 --write docs/STABILITY.md

# The error-against-run-time report: docs/benchmarks.md and docs/benchmarks/
# (about 15 minutes on 2 cores; reads ../shared/scans). See bench/report.py.
$(VENV)/.bench-installed: $(VENV)/.installed requirements-bench.txt
	tools/install_system_deps.sh $(BENCH_PACKAGES)
	tools/setup_venv.sh $(VENV) requirements-bench.txt
	$(VENV)/bin/python -c "import open3d, skimage; print('open3d', open3d.__version__, 'scikit-image', skimage.__version__)"
	touch $@

# SECTIONS=a,b runs those sections alone and rewrites only their blocks.
bench: $(VENV)/.bench-installed
	$(VENV)/bin/python -m bench.report $(if $(SECTIONS),--sections $(SECTIONS))

# The million-node LOD figures, docs/LOD.md's generated block: synthetic tori
# of 24K to 1.3M nodes, GPU passes and CPU reference (several minutes).
bench-lod: $(VENV)/.installed
	$(VENV)/bin/python -m bench.lod --write-doc

# What one node and one fragment cost the GPU passes, per degree: the
# measurements behind core/lod/cost.py's constants (printed, a minute or two).
bench-lod-cost: $(VENV)/.installed
	$(VENV)/bin/python -m bench.lod_cost

# The GPU passes' precision per case against the float64 reference,
# docs/GPU.md's generated block: every case of tests/test_gpu_cases.py plus
# the bunny scan fitted at the default tolerance, at 512² and 1024².
SCANS := $(abspath $(CURDIR)/../shared/scans)
gpu-accuracy: $(VENV)/.installed
	$(VENV)/bin/python tests/test_gpu_cases.py --report --scan $(SCANS)/bunny/bun_zipper.ply --sizes 512 1024 --write-doc

# The walkthrough's screenshots and the README's viewport picture, from the
# real Blender 4.3 UI in the trixie chroot (needs root; about two minutes).
screenshots: $(VENV)/.installed $(TRIMESH_WHEEL) gui-env
	$(VENV)/bin/python tools/make_screenshots.py

clean:
	rm -rf dist out .pytest_cache
	find . -path ./.venv -prune -o -path ./.venv42 -prune -o -path ./.venv45 -prune -o -path ./.cache -prune -o \
		-name __pycache__ -type d -prune -exec rm -rf {} +

# Also the venvs, the downloaded wheel and the chroot (never across a mount).
distclean: clean
	rm -rf wheels $(VENV) $(VENV42) $(VENV45)
	@if [ -d .cache ] && findmnt -rn -o TARGET | grep -q "^$(CURDIR)/.cache"; then \
		echo "something is mounted under .cache; not removing it" >&2; exit 1; fi
	rm -rf --one-file-system .cache
