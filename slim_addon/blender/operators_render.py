"""`slim.render_preview`: the scene camera's view of its SLIM objects, through
the GPU passes, to a PNG file. Works in `blender -b` (render farms).
`object.slim_update_render_geometry`: regenerate the render meshes that
Cycles, EEVEE and Workbench render (blender/render_geometry.py) in a worker
thread, with progress; Esc cancels before anything is written.

Only SLIM objects are drawn, each composited with depth against the others,
over a transparent or world-coloured background (api.render_scene; the
drawing is blender/scene.py's); with `whole_scene`, the scene's other
objects are rendered by Workbench and composited by depth too
(blender/render_composite.py).
"""

from __future__ import annotations

import os
import time

import bpy
from bpy.props import BoolProperty, StringProperty

from .. import api
from ..core.errors import SlimCancelled, SlimError
from ..core.formats.image import write_png
from . import datablock, render_geometry
from .background_job import ModalJobOperator, WorkerJob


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
    whole_scene: BoolProperty(name="Whole Scene", default=False,
                              description="Also the scene's other objects, rendered by Workbench and composited "
                                          "with the SLIM surfaces by depth (else the SLIM surfaces alone)")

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
            image, stats = api.render_scene(context, self.transparent, self.whole_scene)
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


class RenderGeometryJob(WorkerJob):
    thread_name = "slim-render-geometry"
    cancelled_message = "render geometry update cancelled"

    def __init__(self, tasks):
        self.tasks = tasks
        super().__init__()

    def compute(self, progress):
        render_geometry.compute(self.tasks, progress)
        return self.tasks


class SLIM_OT_update_render_geometry(ModalJobOperator, bpy.types.Operator):
    """Regenerate the render meshes (what F12, Cycles, EEVEE and Workbench render) of the SLIM objects
    that are out of date"""

    bl_idname = "object.slim_update_render_geometry"
    bl_label = "Update Render Geometry"
    bl_options = {'UNDO'}  # no redo panel: see ModalJobOperator

    selected_only: BoolProperty(name="Selected Only", default=False,
                                description="Only the selected SLIM objects (else every SLIM object of the file)")
    force: BoolProperty(name="Regenerate All", default=False,
                        description="Regenerate even render meshes that are up to date")

    @classmethod
    def poll(cls, context):
        if context.mode != 'OBJECT':
            cls.poll_message_set("Updating render geometry needs Object Mode")
            return False
        return True

    def _objects(self, context) -> list:
        if self.selected_only:
            return [o for o in context.selected_objects if datablock.is_slim_object(o)]
        return [o for o in bpy.data.objects if datablock.is_slim_object(o)]

    def _start(self, context):
        objects = self._objects(context)
        if not objects:
            self.report({'WARNING'}, "No SLIM objects " + ("selected" if self.selected_only else "in the file"))
            return None
        tasks = render_geometry.plan(objects, self.force)
        if not tasks:
            self.report({'INFO'}, f"Render geometry of {len(objects)} SLIM object(s) is up to date")
            return None
        self._count = len(tasks)
        return RenderGeometryJob(tasks)

    _count = 0

    def status_text(self, text: str) -> str:
        return f"Updating the render geometry of {self._count} mesh(es): {text}"

    def _finish(self, context, job):
        if isinstance(job.error, SlimCancelled):
            self.report({'WARNING'}, "Render geometry update cancelled; nothing was changed")
            return {'CANCELLED'}
        if job.error is not None:
            raise job.error
        report = render_geometry.write(job.tasks)
        for line in report.updated:
            print(f"SLIM render geometry of {line}")
        for line in report.failed:
            self.report({'WARNING'}, f"Render geometry not generated for {line}; it renders without it")
        self.report({'INFO'}, f"Render geometry: {len(report.updated)} mesh(es) updated in {report.seconds:.2f} s"
                              + (f", {len(report.failed)} failed" if report.failed else ""))
        return {'FINISHED'}


CLASSES = (SLIM_OT_render_preview, SLIM_OT_update_render_geometry)
