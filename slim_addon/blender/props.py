"""`obj.slim`: per-object display settings of a SLIM surface.

Every object gets the group; `node_count` is 0 for objects that are not SLIM
surfaces, which is how scripts tell them apart.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty

from ..core import defaults
from . import datablock, render_geometry
from .prefs import SHADING_ITEMS


def tag_view3d_redraw(context=None) -> None:
    screen = getattr(context or bpy.context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == 'VIEW_3D':
            area.tag_redraw()


def _redraw(_self, context):
    tag_view3d_redraw(context)


def _render_resolution_changed(_self, _context):
    render_geometry.KEEPER.schedule()  # the UI keeps render meshes current (no-op in background mode)


def _node_count(self) -> int:
    return datablock.stored_node_count(self.id_data)


class SlimObjectSettings(bpy.types.PropertyGroup):
    node_count: IntProperty(
        name="Nodes", get=_node_count,
        description="Number of SLIM nodes of this object (0 when it is not a SLIM surface)",
    )
    shading: EnumProperty(name="Shading", items=SHADING_ITEMS, default=defaults.SHADING, update=_redraw)
    color: FloatVectorProperty(
        name="Colour", subtype='COLOR', size=3, min=0.0, max=1.0,
        default=defaults.BASE_COLOR, update=_redraw,
        description="Base colour of offscreen previews (Render Preview) of an object without a material; "
                    "the 3D view uses the colour Blender's Solid shading gives meshes",
    )
    use_lod: BoolProperty(
        name="Level of Detail", default=True, update=_redraw,
        description="Draw a cut of the hierarchy instead of every leaf (nodes outside the view are "
                    "skipped either way)",
    )
    lod_mode: EnumProperty(
        name="LOD Criterion", default='error', update=_redraw,
        items=(('error', "Screen Error", "Stop at nodes whose fit error projects below the threshold"),
               ('radius', "Screen Size", "Stop at nodes whose support radius projects below the threshold")),
    )
    lod_error_pixels: FloatProperty(
        name="Error Threshold", default=defaults.LOD_ERROR_PIXELS, min=1e-3, soft_max=4.0, precision=3,
        subtype='PIXEL', update=_redraw,
        description="Projected fit error, in pixels, below which a node is drawn instead of its children",
    )
    lod_radius_pixels: FloatProperty(
        name="Size Threshold", default=defaults.LOD_RADIUS_PIXELS, min=0.1, soft_max=64.0,
        subtype='PIXEL', update=_redraw,
        description="Projected support radius, in pixels, below which a node is drawn instead of its children",
    )
    lod_freeze: BoolProperty(
        name="Freeze Cut", default=False, update=_redraw,
        description="Keep the current cut whatever the view, to inspect it from elsewhere",
    )
    render_resolution: FloatProperty(
        name="Render Resolution", default=0.0, min=0.0, soft_max=0.05, precision=4, step=0.01,
        description="Cell edge of the render mesh that Cycles, EEVEE and Workbench render, as a fraction of "
                    "the bounding-box diagonal (0: automatic, the render mesher's default for the model). "
                    "Changing it makes the render geometry out of date; the next render or save regenerates it",
        update=_render_resolution_changed,
    )
    show_support_spheres: BoolProperty(
        name="Support Spheres", default=False, update=_redraw,
        description="Draw the outlines of the drawn nodes' support spheres",
    )
