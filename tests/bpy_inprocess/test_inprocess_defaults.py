"""The Blender side of "every default once": the registered properties,
operator properties and add-on preferences default to core/defaults.py's
values, read back through bpy's RNA (float properties are float32 there).
The CLI, API and core sides: tests/test_defaults.py."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from slim_addon.blender import prefs  # noqa: E402
from slim_addon.core import defaults  # noqa: E402


def f32(value):
    return np.float32(value)


@pytest.fixture
def settings_rna(addon):
    return bpy.types.Object.bl_rna.properties["slim"].fixed_type.properties


def test_object_settings(settings_rna):
    assert settings_rna["shading"].default == defaults.SHADING
    assert tuple(settings_rna["color"].default_array) == tuple(f32(c) for c in defaults.BASE_COLOR)
    assert settings_rna["lod_error_pixels"].default == f32(defaults.LOD_ERROR_PIXELS)
    assert settings_rna["lod_radius_pixels"].default == f32(defaults.LOD_RADIUS_PIXELS)


def test_a_new_object_gets_the_defaults(empty_file):
    obj = bpy.data.objects.new("plain", None)
    assert obj.slim.shading == defaults.SHADING
    assert tuple(obj.slim.color) == tuple(f32(c) for c in defaults.BASE_COLOR)


def test_preferences(addon):
    rna = prefs.SlimAddonPreferences.bl_rna.properties
    assert rna["default_tolerance"].default == f32(defaults.FIT_TOLERANCE)
    assert rna["default_shading"].default == defaults.SHADING
    # Without the extension enabled (register() called by a script) the same values.
    stand_in = prefs.get_preferences(bpy.context)
    assert (stand_in.default_tolerance, stand_in.default_shading) == (defaults.FIT_TOLERANCE, defaults.SHADING)


def test_operator_properties(addon):
    fit = bpy.ops.object.slim_fit.get_rna_type().properties
    assert fit["tolerance"].default == f32(defaults.FIT_TOLERANCE)
    assert fit["max_degree"].default == str(defaults.FIT_MAX_DEGREE)
    assert fit["relative"].default is True
    to_mesh = bpy.ops.object.slim_to_mesh.get_rna_type().properties
    assert to_mesh["resolution"].default == f32(defaults.MESH_RESOLUTION)
    assert to_mesh["relative"].default is True
    crop = bpy.ops.object.slim_crop.get_rna_type().properties
    assert tuple(crop["size"].default_array) == (f32(defaults.CROP_BOX_SIZE),) * 3
