"""Install the extension zip (argv[1]) into this process's HOME profile,
enable it, and report what got registered to result.json; then disable it
and report again. Run by tests/test_extension.py in a fresh Blender."""

import os
import sys

import bpy
import addon_utils  # importable only once bpy is (it lives in Blender's scripts)

import blender_side

MODULE = "bl_ext.user_default.slim_surfaces"


def slim_registrations() -> dict:
    """What the add-on put into Blender: operators, types and properties
    whose names mention SLIM. Tests assert on these once register() fills in."""
    operators = sorted(
        f"{category}.{name}"
        for category in dir(bpy.ops)
        if not category.startswith("_")
        for name in dir(getattr(bpy.ops, category))
        if "slim" in name.lower() or "slim" in category.lower()
    )
    types = sorted(name for name in dir(bpy.types) if "slim" in name.lower())
    return {"operators": operators, "types": types, "object_has_slim": hasattr(bpy.types.Object, "slim")}


def state() -> dict:
    module = sys.modules.get(MODULE)
    return {
        "in_preferences": MODULE in bpy.context.preferences.addons,
        "loaded": bool(addon_utils.check(MODULE)[1]),
        "imported": module is not None,
        # addon_utils sets this only after the module's register() returned.
        "register_ran": getattr(module, "__addon_enabled__", False) is True,
        "module_file": getattr(module, "__file__", None),
        **slim_registrations(),
    }


zip_path = sys.argv[1]
before = slim_registrations()
result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
enabled = state()

import trimesh  # the bundled wheel (or the venv's own copy in a bpy venv)

site_packages = bpy.utils.user_resource("EXTENSIONS", path=".local")
bundled = [
    os.path.join(root, name)
    for root, _dirs, files in os.walk(site_packages)
    for name in files
    if name == "__init__.py" and os.path.basename(root) == "trimesh"
]

bpy.ops.preferences.addon_disable(module=MODULE)
disabled = state()

blender_side.write_json("result.json", {
    "blender": bpy.app.version_string,
    "install_result": sorted(result),
    "before": before,
    "enabled": enabled,
    "disabled": disabled,
    "extensions_dir": bpy.utils.user_resource("EXTENSIONS"),
    "home": os.environ["HOME"],
    "bundled_trimesh": bundled,
    "trimesh_version": trimesh.__version__,
    "trimesh_file": trimesh.__file__,
})
