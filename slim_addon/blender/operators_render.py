"""`slim.render_preview`: the scene camera's view of its SLIM objects, through
the GPU passes, to a PNG file. Works in `blender -b` (render farms).

Only SLIM objects are drawn (the scene's meshes are not), each composited
with depth against the others, over a transparent or world-coloured
background (api.render_scene; the drawing is blender/scene.py's).
"""

from __future__ import annotations

import os
import time

import bpy
from bpy.props import BoolProperty, StringProperty

from .. import api
from ..core.errors import SlimError
from ..core.formats.image import write_png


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
            image, stats = api.render_scene(context, self.transparent)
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
