"""The in-process bpy lane: Blender (the bpy 5.0.1 module of .venv) runs in
the pytest process, the add-on is registered once per session, and every
test starts from an empty file. Small checks (data-block round trips,
property defaults, operator polls and reports, operator against API) cost
milliseconds here instead of a fresh Blender process each. The extension
zip, bpy 4.2, the Blender 4.3 binary and the GUI keep their fresh processes
(tests/test_blender_*.py); tests/test_gpu_renderer.py and
test_stability_gpu.py import bpy in this process too, without the add-on.

Fixtures: `addon` (the registered slim_addon package), `empty_file` (an
empty file, the add-on still registered); helpers for the tests
in bpy_lane.py.
"""

from __future__ import annotations

import pytest


def _registered() -> bool:
    import bpy

    return hasattr(bpy.types.Object, "slim") and hasattr(bpy.types, "OBJECT_OT_slim_fit")


@pytest.fixture(scope="session")
def addon():
    """slim_addon, registered from the repository for the whole session."""
    pytest.importorskip("bpy")
    import slim_addon

    if not _registered():
        slim_addon.register()
    yield slim_addon
    if _registered():
        slim_addon.unregister()


@pytest.fixture
def empty_file(addon):
    """An empty file (no objects, no camera; the preferences stay). Loading a
    file keeps Python-registered classes and @persistent handlers, so the
    add-on is registered again only if something took it out."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    if not _registered():
        addon.register()
    yield bpy.context
