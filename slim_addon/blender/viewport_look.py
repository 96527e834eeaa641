"""How a SLIM object looks in a 3D view: like a mesh beside it.

Blender draws the carrier's render rows (datablock.configure_display:
'TEXTURED'), so picking, box and circle select, the selection outline,
X-ray, clipping and every shading mode work on them as on any mesh. The
exact GPU preview is composited over them where it reproduces what Blender
would show (`preview_shows`): Solid shading without X-ray, Studio or Flat
lighting, Material, Object or Single colour. The Alt+B clipping region
cuts the exact surface along each ray, as Blender cuts the mesh
(`view_clip_planes`, core/render/clip_region.py). Its depth is
brought towards the eye by DEPTH_BIAS_ERRORS times the render mesh's error
(along the normal: more along grazing rays), so the surface wins over its
own mesh and still hides and is hidden by everything else; its outermost
pixel ring is left to the mesh, which Blender antialiases. Elsewhere
(Wireframe, Material Preview, X-ray, MatCap, the Attribute, Vertex, Texture and Random colours) the view shows the
render mesh as Blender draws it. An object whose render rows are missing
(the keeper makes them seconds after a change) keeps the preview, so it
never vanishes.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.render.options import RenderOptions
from ..core.render.solid_light import DEFAULT_METALLIC, DEFAULT_ROUGHNESS, SolidLighting, world_lighting_rotation
from ..gpu.contract import BIAS_MIN_COS
from . import datablock, render_geometry

# The render mesh lies within its measured error of the surface (Hausdorff,
# against the leaves): the composite brings the surface that far forward
# along its normal (gpu/contract.py BIAS_MIN_COS: along the ray), with a
# margin for the error's sampling. At the silhouette the mesh may still
# show in slivers of a pixel or two, shaded by Blender alike.
DEPTH_BIAS_ERRORS = 1.25
# Solid-mode choices the preview reproduces; the others show the mesh.
PREVIEW_LIGHTS = {'STUDIO': "solid", 'FLAT': "flat"}
PREVIEW_COLOR_TYPES = frozenset({'MATERIAL', 'OBJECT', 'SINGLE'})
DISPLAYS_DRAWING_FACES = frozenset({'TEXTURED', 'SOLID'})
# Rendered shading with these engines draws a SLIM object's render mesh lit
# by the scene (even as 'BOUNDS'); Workbench's Rendered mode is Solid's look.
ENGINES_DRAWING_RENDER_MESHES = frozenset({"CYCLES", "BLENDER_EEVEE", "BLENDER_EEVEE_NEXT"})
NO_MATERIAL_COLOR = (0.8, 0.8, 0.8)  # what Blender's Material colour shows without a material


def engine_draws_it(obj, space) -> bool:
    """Whether the view's render engine draws `obj` (its current render
    mesh in Rendered shading), so the preview would draw it twice. A stale
    render mesh keeps the preview until the keeper has made it current."""
    if space is None or space.shading.type != 'RENDERED':
        return False
    if bpy.context.scene.render.engine not in ENGINES_DRAWING_RENDER_MESHES:
        return False
    mesh = obj.data
    return render_geometry.is_current(mesh, render_geometry.setting_of(render_geometry.users_of(mesh)))


def blender_draws_mesh(obj) -> bool:
    """Whether Blender draws render-mesh faces for `obj` in a 3D view."""
    return obj.display_type in DISPLAYS_DRAWING_FACES and datablock.render_vertex_count(obj.data) > 0


def preview_shows(obj, space) -> bool:
    """Whether the exact preview is drawn for `obj` in `space` (None: an
    offscreen draw, always). In Rendered shading Cycles and EEVEE draw the
    current render mesh themselves (engine_draws_it)."""
    if engine_draws_it(obj, space):
        return False
    if space is None or not blender_draws_mesh(obj):
        return True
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


def view_options(obj, space, view_matrix=None, clipped: bool = False) -> RenderOptions:
    """The preview's shading in a Solid 3D view: Blender's lighting (its
    studio light, rotated with the view for world-space lighting:
    `view_matrix`, world -> view) and colour. `clipped` (an Alt+B region
    is on): a cut opens a closed surface, so back faces are drawn unless
    the view culls them, as Blender does with the mesh; unclipped, an
    oriented model culls them (they are hidden, and cost time)."""
    shading = space.shading
    color = view_color(obj, shading)
    culling = bool(shading.show_backface_culling) if clipped else None
    if obj.slim.shading == 'normal':
        return RenderOptions(shading="normal", base_color=color, backface_culling=culling)
    mode = PREVIEW_LIGHTS.get(shading.light, "studio")
    if mode != "solid":
        return RenderOptions(shading=mode, base_color=color, backface_culling=culling)
    return RenderOptions(shading="solid", base_color=color, solid=solid_lighting(obj, shading, view_matrix),
                         backface_culling=culling)


def view_clip_planes(rv3d) -> np.ndarray | None:
    """The region's Alt+B clipping region as world planes (rows a, b, c, d
    kept where a x + b y + c z + d >= 0, as Blender's clip distances), or
    None. Blender's clip_planes has six rows; the box clip fills four and
    leaves the others zero, which are no plane."""
    if rv3d is None or not rv3d.use_clip_planes:
        return None
    rows = np.array([tuple(p) for p in rv3d.clip_planes], dtype=np.float64).reshape(-1, 4)
    rows = rows[np.linalg.norm(rows[:, :3], axis=1) > 0]
    return rows if len(rows) else None


def solid_lighting(obj, shading, view_matrix=None) -> SolidLighting:
    """Blender's Studio lighting of `obj` in a view with these settings."""
    studio = shading.selected_studio_light
    lights = [(light.use, light.direction, light.diffuse_color, light.specular_color, light.smooth)
              for light in studio.solid_lights]
    rotation = None
    if shading.use_world_space_lighting and view_matrix is not None:
        rotation = world_lighting_rotation(np.asarray(view_matrix, dtype=np.float64)[:3, :3],
                                           shading.studiolight_rotate_z)
    roughness, metallic = DEFAULT_ROUGHNESS, DEFAULT_METALLIC
    material = obj.active_material
    if shading.color_type == 'MATERIAL' and material is not None:
        roughness, metallic = float(material.roughness), float(material.metallic)
    use_specular = bool(shading.show_specular_highlight) and bool(studio.has_specular_highlight_pass)
    return SolidLighting.from_blender(lights, studio.light_ambient, use_specular, rotation, roughness, metallic)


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


def mesh_edges(obj, space) -> bool:
    """Whether the silhouette's outermost pixel ring is left to the render
    mesh Blender drew under the preview: Blender antialiases its edges as
    the viewport's anti-aliasing setting says (the mesh lies within its
    error of the exact silhouette). Not without a mesh, nor offscreen."""
    return space is not None and blender_draws_mesh(obj)
