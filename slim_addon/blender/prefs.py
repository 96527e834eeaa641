"""Add-on preferences: defaults for new SLIM objects and for fitting."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty

from ..core import defaults

SHADING_ITEMS = (
    ('studio', "Lit", "In the 3D view: Blender's Solid lighting (Studio, Flat) and colour, as meshes get; "
     "offscreen previews: the add-on's key and fill light on the base colour"),
    ('normal', "Normal", "Model-space normals as colours"),
)


def _root_package() -> str:
    # This module is <root>.slim_addon.blender.prefs; the extension is <root>.
    # Imported as a bare `slim_addon` package (tests, scripts) there is no
    # root, so the package itself names the preferences.
    suffix = ".slim_addon.blender"
    pkg = __package__ or ""
    return pkg[: -len(suffix)] if pkg.endswith(suffix) else pkg.split(".")[0] or "slim_addon"


ROOT_PACKAGE = _root_package()


class SlimAddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ROOT_PACKAGE

    default_tolerance: FloatProperty(
        name="Default Fit Tolerance",
        description="Fit tolerance for new fits, as a fraction of the mesh's bounding-box diagonal",
        default=defaults.FIT_TOLERANCE, min=1e-6, max=0.49, soft_min=1e-4, soft_max=0.05, precision=4,
    )
    default_shading: EnumProperty(
        name="Default Shading", items=SHADING_ITEMS, default=defaults.SHADING,
        description="Shading of newly imported or fitted SLIM objects",
    )

    def draw(self, _context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "default_tolerance")
        layout.prop(self, "default_shading")


class _Defaults:
    """Stand-in when the add-on runs without being enabled as an extension
    (scripts that call register() directly): the properties' defaults."""

    default_tolerance = defaults.FIT_TOLERANCE
    default_shading = defaults.SHADING


def get_preferences(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon is not None and addon.preferences is not None else _Defaults()
