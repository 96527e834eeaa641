"""Shared fixtures: where things are, and Blender runners that skip with a
clear reason when their environment is absent. See tests/blender_runner.py."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO, VENV42, VENV50


def pytest_configure(config):
    config.addinivalue_line("markers", "blender_binary: needs the Debian trixie Blender 4.3 chroot (`make gui-env`)")
    config.addinivalue_line("markers", "bpy42: needs the bpy 4.2 LTS venv (`make venv42`)")


def pytest_collection_modifyitems(config, items):
    reason = blender_runner.chroot_missing_reason()
    if reason:
        for item in items:
            if "blender_binary" in item.keywords:
                item.add_marker(pytest.mark.skip(reason=reason))
    reason42 = blender_runner.venv_missing_reason(VENV42)
    if reason42:
        for item in items:
            if "bpy42" in item.keywords:
                item.add_marker(pytest.mark.skip(reason=reason42))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def scans_dir() -> Path:
    """The real scans, read-only (<repo>/../shared/scans); skips if absent."""
    if not blender_runner.SCANS.is_dir():
        pytest.skip(f"no scans at {blender_runner.SCANS}")
    return blender_runner.SCANS


BPY_VENVS = {"bpy50": VENV50, "bpy42": VENV42}


@pytest.fixture(params=[pytest.param("bpy50"), pytest.param("bpy42", marks=pytest.mark.bpy42)])
def bpy_venv(request) -> Path:
    """Each bpy venv in turn (5.0.1, then 4.2 LTS, which skips when absent):
    pass it as `venv=` to blender_runner.run_bpy."""
    venv = BPY_VENVS[request.param]
    reason = blender_runner.venv_missing_reason(venv)
    if reason:
        pytest.skip(reason)
    return venv


@pytest.fixture
def run_bpy(tmp_path):
    """run_bpy(script, *args, venv=..., ...) with out_dir defaulting to tmp_path/'out'."""
    return _with_out_dir(blender_runner.run_bpy, tmp_path / "out")


@pytest.fixture
def run_blender(tmp_path):
    """The chroot's Blender 4.3 in background mode; skips if there is none."""
    _skip_without_chroot()
    return _with_out_dir(blender_runner.run_blender, tmp_path / "out")


@pytest.fixture
def run_blender_gui(tmp_path):
    """The chroot's Blender 4.3 GUI under Xvfb; skips if there is none."""
    _skip_without_chroot()
    return _with_out_dir(blender_runner.run_blender_gui, tmp_path / "out")


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    """The extension built from the current sources with Blender's own
    blender_ext.py (validate, then build), once per session."""
    tool = blender_ext_tool()
    wheel = REPO / "wheels" / "trimesh-5.2.5-py3-none-any.whl"
    if not wheel.exists():
        pytest.fail(f"{wheel.relative_to(REPO)} is missing: run `make wheels`")
    out = tmp_path_factory.mktemp("dist") / "slim_surfaces.zip"
    tool("validate", str(REPO))
    tool("build", "--source-dir", str(REPO), "--output-filepath", str(out))
    return out


def blender_ext_tool():
    """A function running Blender's blender_ext.py (from the bpy 5.0.1 wheel)
    with the valid tag list; it raises with the tool's output on failure."""
    scripts = sorted(VENV50.glob("lib/python3.11/site-packages/bpy/*/scripts"))
    if not scripts:
        pytest.fail("bpy is not installed in .venv: run `make venv`")
    cli = scripts[-1] / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts[-1] / "modules" / "_bpy_internal" / "extensions" / "tags.py"

    def tool(command, *args):
        done = subprocess.run([str(VENV50 / "bin" / "python"), str(cli), command, "--valid-tags", str(tags), *args],
                              capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise AssertionError(f"blender_ext.py {command} failed:\n{done.stdout}\n{done.stderr}")
        return done.stdout

    return tool


def _skip_without_chroot():
    reason = blender_runner.chroot_missing_reason()
    if reason:
        pytest.skip(reason)


def _with_out_dir(function, out_dir):
    @functools.wraps(function)
    def call(script, *args, **kwargs):
        kwargs.setdefault("out_dir", out_dir)
        return function(script, *args, **kwargs)

    return call
