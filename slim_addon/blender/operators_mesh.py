"""Object > SLIM > Convert to Mesh: polygonize the active SLIM object.

The polygonizer (core/polygonize.py) is pure numpy, so, as in
operators_fit.py, it runs in a worker thread under a modal timer: progress
in the status bar and the progress cursor, Esc cancels (the progress
callback raises SlimCancelled). The model is read before the thread starts
and the mesh is written after it ends, both on the main thread; the new
object is one undo step. Scripts and `blender -b` run synchronously. The
SLIM object is kept; the mesh object gets its world matrix, smooth shading
and custom split normals from the implicit gradient.
"""

from __future__ import annotations

import threading

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty

from ..core.errors import SlimCancelled, SlimError
from . import datablock

TIMER_SECONDS = 0.1
DEFAULT_RESOLUTION = 1.0 / 200  # of the bounding-box diagonal


class MeshJob:
    """One polygonization in a worker thread; the main thread polls it."""

    def __init__(self, model, options: dict):
        self.model, self.options = model, options
        self.fraction, self.message = 0.0, "starting"
        self.cancel_requested = False
        self.mesh = None  # core.polygonize.PolygonMesh once done
        self.error: Exception | None = None
        self.thread = threading.Thread(target=self.run, name="slim-to-mesh", daemon=True)

    def progress(self, fraction, message="") -> None:
        if self.cancel_requested:
            raise SlimCancelled("conversion to a mesh cancelled")
        self.fraction, self.message = float(fraction), str(message)

    def run(self) -> None:
        from ..core.polygonize import polygonize

        try:
            self.mesh = polygonize(self.model, progress=self.progress, **self.options)
        except Exception as exc:  # handed to the main thread, which reports it
            self.error = exc

    @property
    def done(self) -> bool:
        return not self.thread.is_alive()


def mesh_data_from_polygons(name: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray):
    """A new Blender mesh of triangles, smooth shaded, with the given unit
    vertex normals as custom split normals (Blender 4.1+: no auto smooth)."""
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
    return mesh


class SLIM_OT_to_mesh(bpy.types.Operator):
    """Polygonize the active SLIM surface into a new mesh object (the SLIM object is kept)"""

    bl_idname = "object.slim_to_mesh"
    bl_label = "Convert to Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    resolution: FloatProperty(
        name="Resolution", default=DEFAULT_RESOLUTION, min=1e-6, soft_min=1e-3, soft_max=0.05,
        precision=4, step=0.01,
        description="Cell edge of the polygonizer's lattice (a fraction of the diagonal when relative)",
    )
    relative: BoolProperty(
        name="Relative to Size", default=True,
        description="Resolution as a fraction of the bounding-box diagonal (else in object units)",
    )
    adaptive: BoolProperty(
        name="Adaptive", default=False,
        description="Split edges where the flat triangles stray from the surface (curved regions)",
    )

    _job: MeshJob | None = None
    _timer = None
    _source_name: str = ""

    @classmethod
    def poll(cls, context):
        if not datablock.is_slim_object(context.active_object):
            cls.poll_message_set("Select a SLIM surface to convert")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Converting needs Object Mode")
            return False
        return True

    def _start(self, context) -> MeshJob | None:
        obj = context.active_object
        self._source_name = obj.name
        try:
            model = datablock.model_from_object(obj)
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot convert '{obj.name}': {exc}")
            return None
        options = {"resolution": self.resolution, "relative": self.relative, "adaptive": self.adaptive}
        return MeshJob(model, options)

    # ---------------------------------------------------------- synchronous
    def execute(self, context):
        job = self._start(context)
        if job is None:
            return {'CANCELLED'}
        job.run()
        return self._finish(context, job)

    # ---------------------------------------------------------------- modal
    def invoke(self, context, _event):
        if bpy.app.background:
            return self.execute(context)
        job = self._start(context)
        if job is None:
            return {'CANCELLED'}
        self._job = job
        job.thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context, "starting")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel_requested = True
            self._status(context, "cancelling")
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'} if job.cancel_requested else {'PASS_THROUGH'}
        if not job.done:
            context.window_manager.progress_update(int(100 * job.fraction))
            self._status(context, f"{100 * job.fraction:.0f}% {job.message}")
            return {'RUNNING_MODAL'}
        self._cleanup(context)
        return self._finish(context, job)

    def _status(self, context, text) -> None:
        if context.workspace is not None:
            context.workspace.status_text_set(f"Converting '{self._source_name}' to a mesh: {text} (Esc to cancel)")

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def cancel(self, context):
        if self._job is not None:
            self._job.cancel_requested = True
            self._job.thread.join()
        self._cleanup(context)

    # ---------------------------------------------------------------- result
    def _finish(self, context, job: MeshJob):
        if isinstance(job.error, SlimCancelled):
            self.report({'WARNING'}, "SLIM conversion to a mesh cancelled")
            return {'CANCELLED'}
        if isinstance(job.error, SlimError):
            self.report({'ERROR'}, f"Cannot convert '{self._source_name}': {job.error}")
            return {'CANCELLED'}
        if job.error is not None:
            raise job.error
        source = bpy.data.objects.get(self._source_name)
        if source is None:
            self.report({'ERROR'}, f"'{self._source_name}' was deleted during the conversion")
            return {'CANCELLED'}
        result = job.mesh
        name = f"{source.name}_mesh"
        obj = bpy.data.objects.new(name, mesh_data_from_polygons(name, result.vertices, result.faces, result.normals))
        obj.matrix_world = source.matrix_world.copy()
        context.view_layer.active_layer_collection.collection.objects.link(obj)
        for other in context.selected_objects:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({'INFO'}, f"Converted '{source.name}': {len(result.vertices):,} vertices, "
                              f"{len(result.faces):,} triangles in {result.stats.get('seconds', 0.0):.2f} s")
        return {'FINISHED'}


class VIEW3D_MT_slim(bpy.types.Menu):
    bl_idname = "VIEW3D_MT_slim"
    bl_label = "SLIM"

    def draw(self, _context):
        self.layout.operator(SLIM_OT_to_mesh.bl_idname, icon='MESH_DATA')


def menu_object_slim(self, _context):
    self.layout.menu(VIEW3D_MT_slim.bl_idname)


CLASSES = (SLIM_OT_to_mesh, VIEW3D_MT_slim)
