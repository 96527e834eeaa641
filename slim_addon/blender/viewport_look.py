"""How a SLIM object looks in a 3D view: like a mesh beside it.

Blender draws the carrier's render rows (datablock.configure_display:
'TEXTURED'), so picking, box and circle select, the selection outline,
X-ray, clipping and every shading mode work on them as on any mesh. The
exact GPU preview is composited over them where it reproduces what Blender
would show (`preview_shows`): Solid shading without X-ray or clipping,
Studio or Flat lighting, Material, Object or Single colour. Its depth is
brought towards the eye by DEPTH_BIAS_ERRORS times the render mesh's error
(along the normal: more along grazing rays), so the surface wins over its
own mesh and still hides and is hidden by everything else. Elsewhere
(Wireframe, Material Preview, X-ray, the Alt+B clipping region, MatCap,
the Attribute, Vertex, Texture and Random colours) the view shows the
render mesh as Blender draws it. An object whose render rows are missing
(the keeper makes them seconds after a change) keeps the preview, so it
never vanishes.
"""

from __future__ import annotations

from ..core.render.options import RenderOptions
from ..gpu.contract import BIAS_MIN_COS
from . import datablock

# The render mesh lies within its measured error of the surface (Hausdorff,
# against the leaves): the composite brings the surface that far forward
# along its normal (gpu/contract.py BIAS_MIN_COS: along the ray), with a
# margin for the error's sampling. At the silhouette the mesh may still
# show in slivers of a pixel or two, shaded by Blender alike.
DEPTH_BIAS_ERRORS = 1.25
# Solid-mode choices the preview reproduces; the others show the mesh.
PREVIEW_LIGHTS = {'STUDIO': "studio", 'FLAT': "flat"}
PREVIEW_COLOR_TYPES = frozenset({'MATERIAL', 'OBJECT', 'SINGLE'})
DISPLAYS_DRAWING_FACES = frozenset({'TEXTURED', 'SOLID'})
NO_MATERIAL_COLOR = (0.8, 0.8, 0.8)  # what Blender's Material colour shows without a material


def blender_draws_mesh(obj) -> bool:
    """Whether Blender draws render-mesh faces for `obj` in a 3D view."""
    return obj.display_type in DISPLAYS_DRAWING_FACES and datablock.render_vertex_count(obj.data) > 0


def preview_shows(obj, space, clipped: bool = False) -> bool:
    """Whether the exact preview is drawn for `obj` in `space` (None: an
    offscreen draw, always); `clipped`: the region's Alt+B clipping region
    is on, which Blender applies to the mesh. Rendered shading is
    viewport.py's concern."""
    if space is None or not blender_draws_mesh(obj):
        return True
    if clipped:
        return False
    shading = space.shading
    if shading.type == 'RENDERED':
        return True
    if shading.type != 'SOLID' or shading.show_xray:
        return False
    if obj.slim.shading == 'normal':
        return True  # the add-on's own normal view, drawn over the mesh
    return shading.light in PREVIEW_LIGHTS and shading.color_type in PREVIEW_COLOR_TYPES


def view_color(obj, shading) -> tuple:
    """The base colour Blender's Solid mode gives `obj`'s mesh."""
    kind = shading.color_type
    if kind == 'OBJECT':
        return tuple(float(c) for c in obj.color[:3])
    if kind == 'SINGLE':
        return tuple(float(c) for c in shading.single_color[:3])
    material = obj.active_material
    return tuple(float(c) for c in material.diffuse_color[:3]) if material is not None else NO_MATERIAL_COLOR


def view_options(obj, space) -> RenderOptions:
    """The preview's shading in a Solid 3D view: Blender's lighting and colour."""
    shading = space.shading
    if obj.slim.shading == 'normal':
        return RenderOptions(shading="normal", base_color=view_color(obj, shading))
    return RenderOptions(shading=PREVIEW_LIGHTS.get(shading.light, "studio"), base_color=view_color(obj, shading))


def depth_bias(obj, space) -> float:
    """Model units the composited depth moves towards the eye (0 offscreen
    and where Blender draws no mesh under the preview)."""
    if space is None or not blender_draws_mesh(obj):
        return 0.0
    try:
        error = float(obj.data.get(datablock.PROP_RENDER_ERROR, 0.0))
    except (TypeError, ValueError):
        error = 0.0
    return DEPTH_BIAS_ERRORS * max(error, 0.0)


def occlusion_margin(obj, space) -> float:
    """How much nearer than the scene's depth a node's hit may still show
    (the bias along the most grazing ray): occlusion culling grows the
    supports by it."""
    return depth_bias(obj, space) / BIAS_MIN_COS
