"""Shared fixtures: where things are, and Blender runners that skip with a
clear reason when their environment is absent. See slim_verify/blender_runner.py."""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import BINARIES, BPY_VENVS, REPO, VENV50


def pytest_configure(config):
    config.addinivalue_line("markers", "blender_binary: needs a Blender binary chroot "
                            "(trixie's 4.3: `make gui-env`; sid's 5.2: `make sid-env`)")
    config.addinivalue_line("markers", "blender43: runs on Debian trixie's Blender 4.3 binary (`make gui-env`)")
    config.addinivalue_line("markers", "blender52: runs on Debian sid's Blender 5.2 LTS binary (`make sid-env`)")
    config.addinivalue_line("markers", "vulkan: runs Blender with --gpu-backend vulkan (Mesa's lavapipe)")
    config.addinivalue_line("markers", "bpy45: needs the bpy 4.5 LTS venv (`make venv45`)")
    config.addinivalue_line("markers", "bpy42: needs the bpy 4.2 LTS venv (`make venv42`)")


def pytest_collection_modifyitems(config, items):
    """Skip, with the reason, what this machine lacks: a binary test whose
    chroot is missing (blender52 marks the 5.2 ones; other blender_binary
    tests need 4.3), a bpy45/bpy42 test whose venv is missing."""
    chroot_reasons = {binary.lane: blender_runner.chroot_missing_reason(version)
                      for version, binary in BINARIES.items()}
    venv_reasons = {lane: blender_runner.venv_missing_reason(venv) for lane, (venv, _) in BPY_VENVS.items()}
    for item in items:
        if "blender_binary" in item.keywords:
            lane = "blender52" if "blender52" in item.keywords else "blender43"
            if chroot_reasons[lane]:
                item.add_marker(pytest.mark.skip(reason=chroot_reasons[lane]))
        for lane in ("bpy45", "bpy42"):
            if lane in item.keywords and venv_reasons[lane]:
                item.add_marker(pytest.mark.skip(reason=venv_reasons[lane]))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def scans_dir() -> Path:
    """The real scans, read-only (<repo>/../shared/scans); skips if absent."""
    if not blender_runner.SCANS.is_dir():
        pytest.skip(f"no scans at {blender_runner.SCANS}")
    return blender_runner.SCANS


@pytest.fixture(params=blender_runner.bpy_lane_params())
def bpy_venv(request) -> Path:
    """Each bpy venv in turn (5.0.1, then 4.5 LTS and 4.2 LTS, which skip
    when absent): pass it as `venv=` to blender_runner.run_bpy."""
    venv = BPY_VENVS[request.param][0]
    reason = blender_runner.venv_missing_reason(venv)
    if reason:
        pytest.skip(reason)
    return venv


@pytest.fixture(params=blender_runner.binary_lane_params())
def blender_version(request) -> str:
    """Each Blender binary in turn ("4.3", then "5.2"), skipping one whose
    chroot is missing: pass it as `blender=` to run_blender/run_blender_gui."""
    reason = blender_runner.chroot_missing_reason(request.param)
    if reason:
        pytest.skip(reason)
    return request.param


@pytest.fixture
def run_bpy(tmp_path):
    """run_bpy(script, *args, venv=..., ...) with out_dir defaulting to tmp_path/'out'."""
    return _with_out_dir(blender_runner.run_bpy, tmp_path / "out")


@pytest.fixture
def run_blender(tmp_path):
    """A chroot's Blender in background mode (4.3 unless `blender=` says
    otherwise); the call skips the test if that chroot is missing."""
    return _skipping(_with_out_dir(blender_runner.run_blender, tmp_path / "out"))


@pytest.fixture
def run_blender_gui(tmp_path):
    """A chroot's Blender GUI under Xvfb (4.3 unless `blender=` says
    otherwise); the call skips the test if that chroot is missing."""
    return _skipping(_with_out_dir(blender_runner.run_blender_gui, tmp_path / "out"))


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


def _skipping(function):
    @functools.wraps(function)
    def call(script, *args, **kwargs):
        reason = blender_runner.chroot_missing_reason(kwargs.get("blender", "4.3"))
        if reason:
            pytest.skip(reason)
        return function(script, *args, **kwargs)

    return call


def _with_out_dir(function, out_dir):
    @functools.wraps(function)
    def call(script, *args, **kwargs):
        kwargs.setdefault("out_dir", out_dir)
        return function(script, *args, **kwargs)

    return call


@pytest.fixture
def torus_xyz(tmp_path) -> Path:
    """A 3,000-point torus scan with exact normals, as an XYZ file (the CLI
    fit tests' input)."""
    import numpy as np

    rng = np.random.default_rng(0)
    t, f = rng.random(3000) * 2 * np.pi, rng.random(3000) * 2 * np.pi
    n = np.c_[np.cos(t) * np.cos(f), np.sin(t) * np.cos(f), np.sin(f)]
    p = np.c_[np.cos(t), np.sin(t), np.zeros(3000)] + 0.35 * n
    path = tmp_path / "torus.xyz"
    np.savetxt(path, np.c_[p, n], fmt="%.17g")
    return path


@pytest.fixture(scope="module")
def renderer():
    """One GPU renderer per test module (tests/test_gpu_renderer.py,
    test_frame_cache.py), freed at its end; skips without bpy."""
    pytest.importorskip("bpy")
    from slim_addon.blender.gpu_context import ensure_gpu_context
    from slim_addon.blender.gpu_renderer import SlimGpuRenderer

    ensure_gpu_context()
    r = SlimGpuRenderer()
    yield r
    r.free()
