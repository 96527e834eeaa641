"""Blender data in and out of the scripting API (slim_addon/api.py): the
geometry a fit reads from an object, the objects that a fit, an import or a
conversion to a mesh adds to the scene, and the scene camera's view of the
SLIM objects (Render Preview). Runs on the main thread only.

A render includes the objects F12 would render: in a collection that is
neither excluded from the view layer nor disabled for renders, and not
disabled for renders themselves.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.errors import SlimError
from ..core.model import SlimModel
from ..core.model.colours import linear_to_srgb
from . import datablock, render_geometry, viewport
from .gpu_context import ensure_gpu_context
from .prefs import get_preferences


# ------------------------------------------------------------------ reading
def points_of(context, obj) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Evaluated geometry in the object's own space (float64): vertex
    positions, unit normals when it has them (a surface mesh's vertex
    normals, or a `normal` POINT attribute of a point cloud; None for bare
    points) and triangles (None for point clouds)."""
    points, normals, faces, _ = scan_arrays_of(context, obj)
    return points, normals, faces


def scan_arrays_of(context, obj):
    """points_of's arrays and the vertex colours (V, 3) linear RGB of the
    active colour attribute (POINT, or CORNER averaged per vertex; FLOAT or
    BYTE colours, both read as scene-linear floats), None without one."""
    depsgraph = context.evaluated_depsgraph_get()
    obj_eval = obj.evaluated_get(depsgraph)
    if obj.type == 'POINTCLOUD':
        cloud = obj_eval.data
        count = len(cloud.points)
        points = _read_vectors(cloud.attributes.get("position"), count)
        colors = next((_read_colors(a, count) for a in cloud.attributes
                       if a.data_type in COLOR_TYPES and a.domain == 'POINT'), None)
        return points, _optional_normals(cloud.attributes, count), None, colors
    mesh = obj_eval.to_mesh()
    try:
        n = len(mesh.vertices)
        points = np.empty(3 * n, dtype=np.float32)
        mesh.vertices.foreach_get("co", points)
        points = points.reshape(-1, 3).astype(np.float64)
        faces = None
        if len(mesh.polygons):
            normals = np.empty(3 * n, dtype=np.float32)
            mesh.vertex_normals.foreach_get("vector", normals)
            normals = normals.reshape(-1, 3).astype(np.float64)
            mesh.calc_loop_triangles()
            faces = np.empty(3 * len(mesh.loop_triangles), dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", faces)
            faces = faces.reshape(-1, 3).astype(np.int64)
        else:
            normals = _optional_normals(mesh.attributes, n)
        colors = _vertex_colors(mesh, n)
    finally:
        obj_eval.to_mesh_clear()
    return points, normals, faces, colors


COLOR_TYPES = ('FLOAT_COLOR', 'BYTE_COLOR')


def _read_colors(attr, count) -> np.ndarray:
    out = np.empty(4 * count, dtype=np.float32)
    attr.data.foreach_get("color", out)  # scene-linear for byte colours too
    return np.clip(out.reshape(-1, 4)[:, :3].astype(np.float64), 0.0, 1.0)


def _vertex_colors(mesh, n: int):
    attr = mesh.color_attributes.active_color
    if attr is None or attr.data_type not in COLOR_TYPES or n == 0:
        return None
    if attr.domain == 'POINT':
        return _read_colors(attr, n)
    if attr.domain != 'CORNER':
        return None
    corner = _read_colors(attr, len(mesh.loops))
    vertex = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", vertex)
    total = np.zeros((n, 3))
    np.add.at(total, vertex, corner)
    count = np.bincount(vertex, minlength=n)[:, None]
    # A vertex no face uses has no corner colour: mid grey, like an unpainted one.
    return np.where(count > 0, total / np.maximum(count, 1), 0.5)


def _read_vectors(attr, count) -> np.ndarray:
    out = np.empty(3 * count, dtype=np.float32)
    attr.data.foreach_get("vector", out)
    return out.reshape(-1, 3).astype(np.float64)


def _optional_normals(attributes, count):
    for name in ("normal", "normals", "N"):
        attr = attributes.get(name)
        if attr is not None and attr.data_type == 'FLOAT_VECTOR' and attr.domain == 'POINT':
            return _read_vectors(attr, count)
    return None


# ------------------------------------------------------------------ writing
def add_slim_object(context, model: SlimModel, name: str, shading: str | None = None):
    """A new SLIM object in the active collection, selected and active, with
    `shading` (default: the add-on preference). A bad model creates nothing."""
    obj = datablock.object_from_model(context, model, name)
    obj.slim.shading = shading if shading is not None else get_preferences(context).default_shading
    return obj


def add_mesh_object(context, name: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray):
    """A new triangle-mesh object in the active collection, selected and
    active: smooth shaded, with the given unit vertex normals as custom split
    normals (Blender 4.1+: no auto smooth)."""
    mesh = bpy.data.meshes.new(name)
    n_faces = len(faces)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(3 * n_faces)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(n_faces)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n_faces, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(n_faces, 3, dtype=np.int32))
    mesh.polygons.foreach_set("use_smooth", np.ones(n_faces, dtype=bool))
    mesh.update(calc_edges=True)
    mesh.validate(clean_customdata=False)
    mesh.normals_split_custom_set_from_vertices(normals.astype(np.float32))
    return datablock.link_as_active(context, bpy.data.objects.new(name, mesh))


# ---------------------------------------------------------------- rendering
def render_visible_objects(view_layer) -> list:
    """SLIM objects of the view layer that a final render would include."""
    found, seen = [], set()

    def walk(layer_collection, hidden):
        if layer_collection.exclude:
            return
        hidden = hidden or layer_collection.collection.hide_render
        if not hidden:
            for obj in layer_collection.collection.objects:
                if obj.session_uid not in seen and not obj.hide_render and datablock.is_slim_object(obj):
                    seen.add(obj.session_uid)
                    found.append(obj)
        for child in layer_collection.children:
            walk(child, hidden)

    walk(view_layer.layer_collection, False)
    return found


def camera_matrices(scene, depsgraph, width: int, height: int):
    """World -> view and the OpenGL projection of the scene camera."""
    camera = scene.camera.evaluated_get(depsgraph)
    render = scene.render
    projection = camera.calc_matrix_camera(depsgraph, x=width, y=height,
                                           scale_x=render.pixel_aspect_x, scale_y=render.pixel_aspect_y)
    view = camera.matrix_world.inverted()
    return np.array(view, dtype=np.float64), np.array(projection, dtype=np.float64)


def render_border(render, width: int, height: int) -> tuple[int, int, int, int] | None:
    """The scene's render border in pixels, (x0, y0, x1, y1) from the
    bottom left, x1 and y1 exclusive, or None without one. Blender
    truncates the border's fractions of the resolution the same way
    (tests/bpy_inprocess/test_inprocess_render_composite.py checks it
    against a Workbench render)."""
    if not render.use_border:
        return None
    x0, x1 = int(render.border_min_x * width), int(render.border_max_x * width)
    y0, y1 = int(render.border_min_y * height), int(render.border_max_y * height)
    if x1 <= x0 or y1 <= y0:
        raise SlimError(f"the render border holds no pixel at {width}x{height} (Output > Format > Render Region)")
    return x0, y0, x1, y1


def apply_border(image: np.ndarray, border, crop: bool) -> np.ndarray:
    """As Blender's F12 with a render region: the pixels outside it empty
    (transparent black), or with `crop` the region alone. Row 0 is the top."""
    if border is None:
        return image
    height = image.shape[0]
    x0, y0, x1, y1 = border
    rows = slice(height - y1, height - y0)
    if crop:
        return np.ascontiguousarray(image[rows, x0:x1])
    out = np.zeros_like(image)
    out[rows, x0:x1] = image[rows, x0:x1]
    return out


def render_scene_image(context, transparent: bool = True, whole_scene: bool = False) -> tuple[np.ndarray, list]:
    """(H, W, 4) float32 image, row 0 at the top, and per-object stats. With
    `whole_scene`, the scene's other objects (rendered by Workbench) are
    composited with the SLIM passes by depth (render_composite.py). The
    scene's render region (Ctrl+B in camera view) applies as in F12: the
    outside empty, or the image cropped to it (Crop to Render Region)."""
    scene = context.scene
    if not whole_scene:
        image, _depth, stats = render_slim_layers(context, transparent)
        border = render_border(scene.render, image.shape[1], image.shape[0])
        return apply_border(image, border, scene.render.use_crop_to_border), stats
    from . import render_composite

    if scene.camera is None:
        raise SlimError(f"scene '{scene.name}' has no camera")
    image, depth, stats = render_slim_layers(context, True)
    height, width = image.shape[:2]
    border = render_border(scene.render, width, height)
    view, projection = camera_matrices(scene, context.evaluated_depsgraph_get(), width, height)
    others, others_depth = render_composite.render_others(context, width, height, border)
    others = np.concatenate([linear_to_srgb(others[..., :3]), others[..., 3:]], axis=-1)
    slim_depth = render_composite.planar_depth(depth, projection)
    image = render_composite.composite(image, slim_depth, others, others_depth, _background(scene, transparent))
    return apply_border(image, border, scene.render.use_crop_to_border), stats


def _background(scene, transparent: bool) -> tuple:
    if transparent:
        return (0.0, 0.0, 0.0, 0.0)
    if scene.world is None:
        return (0.05, 0.05, 0.05, 1.0)
    return (*scene.world.color, 1.0)


def render_slim_layers(context, transparent: bool = True) -> tuple[np.ndarray, np.ndarray, list]:
    """(H, W, 4) float32 image and (H, W) window depth (1 where no SLIM
    surface), row 0 at the top, and per-object stats: the SLIM passes only."""
    import gpu

    scene = context.scene
    if scene.camera is None:
        raise SlimError(f"scene '{scene.name}' has no camera")
    with render_geometry.suspended():  # its warm-up render in `-b` needs no render meshes
        ensure_gpu_context()
    render = scene.render
    width = max(1, render.resolution_x * render.resolution_percentage // 100)
    height = max(1, render.resolution_y * render.resolution_percentage // 100)
    depsgraph = context.evaluated_depsgraph_get()
    view, projection = camera_matrices(scene, depsgraph, width, height)
    objects = render_visible_objects(context.view_layer)
    background = _background(scene, transparent)
    color = gpu.types.GPUTexture((width, height), format='RGBA32F')
    depth = gpu.types.GPUTexture((width, height), format='DEPTH_COMPONENT32F')
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    with framebuffer.bind():
        framebuffer.clear(color=background, depth=1.0)
        gpu.state.viewport_set(0, 0, width, height)
        stats = viewport.draw_objects(objects, view, projection, width, height)
        buffer = framebuffer.read_color(0, 0, width, height, 4, 0, 'FLOAT')
        depth_buffer = framebuffer.read_depth(0, 0, width, height)
    buffer.dimensions = width * height * 4  # a multi-dimensional Buffer reads back scrambled
    depth_buffer.dimensions = width * height
    image = np.array(buffer, dtype=np.float32).reshape(height, width, 4)[::-1]
    depth = np.array(depth_buffer, dtype=np.float32).reshape(height, width)[::-1]
    return image, depth, list(zip(objects, stats))
