"""The Blender extension: the manifest validates, the zip holds exactly the
add-on, and it installs, enables (register() runs) and disables in a clean
profile on bpy 5.0.1, bpy 4.2 LTS and the Blender 4.3 binary."""

import re
import tomllib
import zipfile

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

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


# What the add-on needs at run time, beyond the modules that the root
# __init__.py reaches by import: the manifest, the bundled wheel, the shaders.
RUNTIME_DATA = {"blender_manifest.toml", "wheels/trimesh-5.2.5-py3-none-any.whl"}


def runtime_modules() -> set[str]:
    """Every .py file that the extension's entry point reaches through
    relative imports (at any depth, function-level imports included): the
    add-on's run-time code, read statically from the sources."""
    import ast

    seen, todo = set(), [REPO / "__init__.py"]
    while todo:
        path = todo.pop()
        rel = path.relative_to(REPO).as_posix()
        if rel in seen:
            continue
        seen.add(rel)
        package = path.parent if path.name != "__init__.py" else path.parent
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ImportFrom) or node.level == 0:
                continue
            base = package
            for _ in range(node.level - 1):
                base = base.parent
            target = base.joinpath(*(node.module or "").split(".")) if node.module else base
            candidates = [target.with_suffix(".py"), target / "__init__.py"]
            candidates += [target / f"{alias.name}.py" for alias in node.names]
            candidates += [target / alias.name / "__init__.py" for alias in node.names]
            for parent in [target, *target.parents]:  # importing a.b.c runs a/__init__ and a/b/__init__
                if parent == REPO:
                    break
                candidates.append(parent / "__init__.py")
            todo.extend(c for c in candidates if c.is_file())
    return seen


def test_zip_holds_exactly_what_the_addon_runs(extension_zip):
    names = {name for name in zipfile.ZipFile(extension_zip).namelist() if not name.endswith("/")}
    shaders = {path.relative_to(REPO).as_posix() for path in (REPO / "gpu_shaders").glob("*.glsl")}
    expected = RUNTIME_DATA | shaders | runtime_modules()
    assert shaders, "no shaders in the sources"
    missing, extra = sorted(expected - names), sorted(names - expected)
    assert not missing, f"the add-on needs these and the zip lacks them: {missing}"
    assert not extra, f"the zip carries what the add-on never runs: {extra}"
    assert not any(name.startswith(("slim_verify/", "slim_addon/cli/")) for name in expected)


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
    check_install_report(run.json(), blender_runner.bpy_version_prefix(bpy_venv))


def test_install_enable_disable_in_blender_binary(run_blender, extension_zip, blender_version):
    run = run_blender(SCRIPTS / "install_extension.py", extension_zip, binds=[extension_zip.parent],
                      blender=blender_version).check()
    report = run.json()
    check_install_report(report, blender_version)
    # Debian's Blender Python has no trimesh of its own: this one is the bundled wheel.
    assert report["trimesh_version"] == "5.2.5"
    assert report["trimesh_file"].startswith(report["home"])
