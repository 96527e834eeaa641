"""The Blender extension: the manifest validates, the zip holds exactly the
add-on, and it installs, enables (register() runs) and disables in a clean
profile on bpy 5.0.1, bpy 4.2 LTS and the Blender 4.3 binary."""

import re
import tomllib
import zipfile

import pytest

from blender_runner import REPO

SCRIPTS = REPO / "tests" / "blender_scripts"
MODULE = "bl_ext.user_default.slim_surfaces"


@pytest.fixture(scope="module")
def manifest():
    return tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))


def test_manifest_fields(manifest):
    assert manifest["schema_version"] == "1.0.0"
    assert manifest["id"] == "slim_surfaces"
    assert re.fullmatch(r"\d+\.\d+\.\d+", manifest["version"])
    assert manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert all(entry.startswith("SPDX:") for entry in manifest["license"])
    assert "files" in manifest["permissions"]


def test_bundled_wheel_matches_the_pinned_trimesh(manifest):
    pins = dict(
        line.split("==") for line in (REPO / "requirements-dev.txt").read_text().splitlines()
        if "==" in line and not line.startswith("#")
    )
    assert manifest["wheels"] == [f"./wheels/trimesh-{pins['trimesh']}-py3-none-any.whl"]
    assert not any("numpy" in wheel for wheel in manifest["wheels"])  # Blender's own


def test_manifest_validates_with_blender_ext(extension_zip):
    # extension_zip ran `blender_ext.py validate` on the sources and then
    # `build`; validating the built archive checks what users install.
    from conftest import blender_ext_tool

    assert "success" in blender_ext_tool()("validate", str(extension_zip)).lower()


def test_zip_holds_the_addon_and_nothing_else(extension_zip):
    names = set(zipfile.ZipFile(extension_zip).namelist())
    assert {"blender_manifest.toml", "__init__.py", "wheels/trimesh-5.2.5-py3-none-any.whl"} <= names
    shipped_sources = {
        path.relative_to(REPO).as_posix()
        for folder in ("slim_addon", "gpu_shaders")
        for path in (REPO / folder).rglob("*")
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"
    }
    missing = shipped_sources - names
    assert not missing, f"not in the zip: {sorted(missing)}"
    assert any(name.startswith("gpu_shaders/") and name.endswith(".glsl") for name in names), "no shaders in the zip"
    leaked = sorted(
        name for name in names
        if re.match(r"(tests|bench|docs|tools|sample_models|dist|out|\.venv\w*|\.cache|\.git\w*)(/|$)", name)
        or "__pycache__" in name or name.endswith((".pyc", ".zip")) or "numpy" in name
    )
    assert not leaked, f"developer files in the zip: {leaked}"


def assert_registered(report, *operator_ids):
    """The add-on's register() ran; once the Blender layer registers
    operators, name them here, e.g. assert_registered(r, "import_scene.slim")."""
    enabled = report["enabled"]
    assert enabled["in_preferences"] and enabled["loaded"] and enabled["imported"]
    assert enabled["register_ran"]
    missing = set(operator_ids) - set(enabled["operators"])
    assert not missing, f"operators not registered: {sorted(missing)}"


def check_install_report(report, version_prefix):
    assert report["blender"].startswith(version_prefix)
    assert report["install_result"] == ["FINISHED"]
    assert report["before"]["operators"] == []  # a clean profile: nothing of ours before
    assert_registered(report)
    # It runs from the installed copy in the temporary HOME, not from the repository.
    module_file = report["enabled"]["module_file"]
    assert module_file.startswith(report["home"]) and module_file.startswith(report["extensions_dir"])
    assert report["bundled_trimesh"], "the bundled trimesh wheel was not installed"
    assert all(path.startswith(report["home"]) for path in report["bundled_trimesh"])
    # unregister() ran and took everything back out.
    disabled = report["disabled"]
    assert not disabled["in_preferences"] and not disabled["loaded"]
    assert disabled["operators"] == report["before"]["operators"]
    assert disabled["types"] == report["before"]["types"]
    assert disabled["object_has_slim"] == report["before"]["object_has_slim"]


def test_install_enable_disable_in_bpy(bpy_venv, run_bpy, extension_zip):
    run = run_bpy(SCRIPTS / "install_extension.py", extension_zip, venv=bpy_venv).check()
    check_install_report(run.json(), "4.2" if bpy_venv.name == ".venv42" else "5.0")


@pytest.mark.blender_binary
def test_install_enable_disable_in_blender_43_binary(run_blender, extension_zip):
    run = run_blender(SCRIPTS / "install_extension.py", extension_zip, binds=[extension_zip.parent]).check()
    report = run.json()
    check_install_report(report, "4.3")
    # Debian's Blender Python has no trimesh of its own: this one is the bundled wheel.
    assert report["trimesh_version"] == "5.2.5"
    assert report["trimesh_file"].startswith(report["home"])
