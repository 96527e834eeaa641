"""Shared by the Blender-integration scripts (tests/test_blender_*.py run
them in fresh Blender processes): load the add-on from the repository or
from the installed extension zip, compare models bit for bit, build scenes.
"""

import atexit
import importlib
import os
import sys

import bpy
import numpy as np

REPO = os.environ["SLIM_REPO"]
SAMPLES = os.path.join(REPO, "sample_models")
EXTENSION_MODULE = "bl_ext.user_default.slim_surfaces"
FIELDS = ("centers", "radii", "degrees", "coeffs", "parents", "errors")


class Addon:
    """The add-on's modules, wherever they were loaded from."""

    def __init__(self, package: str):
        self.package = package
        for attribute, name in (("io", "core.formats.model_io"), ("model", "core.model.slim_model"),
                                ("errors", "core.errors"), ("polynomial", "core.model.polynomial"),
                                ("datablock", "blender.datablock"), ("viewport", "blender.viewport"),
                                ("operators_io", "blender.operators_io"), ("gpu_context", "blender.gpu_context")):
            setattr(self, attribute, importlib.import_module(f"{package}.{name}"))


def load_addon(mode: str) -> Addon:
    """mode 'repo': import slim_addon from the repository and register();
    'zip:PATH': install the built extension into this HOME and enable it."""
    if mode == "repo":
        import slim_addon

        slim_addon.register()
        # Also needed because bpy 4.2 segfaults at exit while Python classes
        # are still registered.
        atexit.register(slim_addon.unregister)
        return Addon("slim_addon")
    if mode.startswith("zip:"):
        result = bpy.ops.extensions.package_install_files(
            filepath=mode[4:], repo="user_default", enable_on_install=True)
        assert result == {'FINISHED'}, result
        assert EXTENSION_MODULE in bpy.context.preferences.addons
        return Addon(EXTENSION_MODULE + ".slim_addon")
    raise SystemExit(f"unknown add-on mode {mode!r}")


def sample(name: str) -> str:
    return os.path.join(SAMPLES, name)


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def model_diff(a, b) -> list:
    """Names of the fields that differ (bits, shapes, dtypes); [] when equal."""
    out = [f for f in FIELDS if not same_bits(getattr(a, f), getattr(b, f))]
    if a.oriented != b.oriented:
        out.append("oriented")
    if a.metadata != b.metadata:
        out.append("metadata")
    return out


def fresh_file():
    """An empty file; the preferences (enabled extensions) stay."""
    bpy.ops.wm.read_homefile(use_empty=True)


def import_file(path: str):
    """Run the import operator as the UI would (pushing its undo step);
    returns the new active object."""
    result = bpy.ops.import_scene.slim('EXEC_DEFAULT', True, filepath=path)
    assert result == {'FINISHED'}, result
    return bpy.context.view_layer.objects.active


def data_counts() -> dict:
    return {name: len(getattr(bpy.data, name)) for name in
            ("objects", "meshes", "collections", "materials", "images", "libraries")}


def call_operator(op, *args, **kwargs):
    """(result set, error text): operators that report ERROR raise in scripts."""
    try:
        return sorted(op(*args, **kwargs)), ""
    except RuntimeError as exc:
        return ["CANCELLED"], str(exc)


def run_cancelled_after(job, calls: int = 3, timeout: float = 120) -> list[float]:
    """Run a WorkerJob in its thread, asking it to cancel (as Esc does in the
    modal operator) at its `calls`-th progress report; the fractions seen."""
    seen = []
    original_progress = job.progress

    def watching(fraction, message=""):
        seen.append(float(fraction))
        original_progress(fraction, message)
        if len(seen) == calls:
            job.cancel_requested = True

    job.progress = watching
    job.thread.start()
    job.thread.join(timeout=timeout)
    return seen


def flush_stdout():
    sys.stdout.flush()
    sys.stderr.flush()
