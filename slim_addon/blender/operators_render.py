"""`slim.render_preview`: the scene camera's view of its SLIM objects, through
the GPU passes, to a PNG file. Works in `blender -b` (render farms).

Only SLIM objects are drawn (the scene's meshes are not), each composited
with depth against the others, over a transparent or world-coloured
background. Objects count when F12 would render them: in a collection that
is neither excluded from the view layer nor disabled for renders, and not
disabled for renders themselves.
"""

from __future__ import annotations

import os
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty

from ..core.errors import SlimError
from ..core.formats.image import write_png
from . import datablock, viewport
from .gpu_context import ensure_gpu_context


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


def render_scene_image(context, transparent: bool = True) -> tuple[np.ndarray, list]:
    """(H, W, 4) float32 image, row 0 at the top, and per-object stats."""
    import gpu

    scene = context.scene
    if scene.camera is None:
        raise SlimError(f"scene '{scene.name}' has no camera")
    ensure_gpu_context()
    render = scene.render
    width = max(1, render.resolution_x * render.resolution_percentage // 100)
    height = max(1, render.resolution_y * render.resolution_percentage // 100)
    depsgraph = context.evaluated_depsgraph_get()
    view, projection = camera_matrices(scene, depsgraph, width, height)
    objects = render_visible_objects(context.view_layer)
    if transparent or scene.world is None:
        background = (0.0, 0.0, 0.0, 0.0) if transparent else (0.05, 0.05, 0.05, 1.0)
    else:
        background = (*scene.world.color, 1.0)
    color = gpu.types.GPUTexture((width, height), format='RGBA32F')
    depth = gpu.types.GPUTexture((width, height), format='DEPTH_COMPONENT32F')
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    with framebuffer.bind():
        framebuffer.clear(color=background, depth=1.0)
        gpu.state.viewport_set(0, 0, width, height)
        stats = viewport.draw_objects(objects, view, projection, width, height)
        buffer = framebuffer.read_color(0, 0, width, height, 4, 0, 'FLOAT')
    buffer.dimensions = width * height * 4  # a multi-dimensional Buffer reads back scrambled
    image = np.array(buffer, dtype=np.float32).reshape(height, width, 4)[::-1]
    return image, list(zip(objects, stats))


class SLIM_OT_render_preview(bpy.types.Operator):
    """Render the scene camera's view of the SLIM objects to an image file"""

    bl_idname = "slim.render_preview"
    bl_label = "Render SLIM Preview"
    bl_options = {'REGISTER'}

    filepath: StringProperty(
        name="File Path", subtype='FILE_PATH', default="",
        description="PNG file to write (empty: the scene's output path for the current frame)",
    )
    transparent: BoolProperty(name="Transparent", default=True,
                              description="Transparent background (else the world colour)")

    def invoke(self, context, _event):
        if not self.filepath:
            self.filepath = bpy.path.ensure_ext(bpy.path.clean_name(context.scene.name) + "_slim", ".png")
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        path = self.filepath or context.scene.render.frame_path(frame=context.scene.frame_current)
        path = os.path.splitext(bpy.path.abspath(path))[0] + ".png" if not path.lower().endswith(".png") \
            else bpy.path.abspath(path)
        start = time.perf_counter()
        try:
            image, stats = render_scene_image(context, self.transparent)
            write_png(path, image)
        except SlimError as exc:
            self.report({'ERROR'}, f"SLIM preview not rendered: {exc}")
            return {'CANCELLED'}
        except OSError as exc:
            self.report({'ERROR'}, f"SLIM preview not written to {path}: {exc.strerror or exc}")
            return {'CANCELLED'}
        drawn = sum(s.drawn_nodes for _, s in stats)
        for obj, s in stats:
            if s.error:
                self.report({'WARNING'}, f"'{obj.name}' was not drawn: {s.error}")
        self.report({'INFO'}, f"SLIM preview: {len(stats)} object(s), {drawn} nodes drawn, "
                              f"{(time.perf_counter() - start) * 1e3:.0f} ms, written to {path}")
        return {'FINISHED'}


CLASSES = (SLIM_OT_render_preview,)
