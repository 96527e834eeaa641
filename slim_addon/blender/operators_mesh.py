"""Object > SLIM > Convert to Mesh: polygonize the active SLIM object.

The polygonizer (api.to_mesh, the call a script makes) is pure numpy, so,
as in operators_fit.py, it runs in a worker thread under a modal timer:
progress in the status bar and the progress cursor, Esc cancels (the progress
callback raises SlimCancelled). The model is read before the thread starts
and the mesh is written after it ends, both on the main thread; the new
object is one undo step. Scripts and `blender -b` run synchronously. The
SLIM object is kept; the mesh object gets its world matrix, smooth shading
and custom split normals from the implicit gradient.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, FloatProperty

from .. import api
from ..core import defaults
from ..core.errors import SlimCancelled, SlimError
from .polls import active_slim_poll
from .background_job import ModalJobOperator, WorkerJob


class MeshJob(WorkerJob):
    """One polygonization in a worker thread; the main thread polls it."""

    thread_name = "slim-to-mesh"
    cancelled_message = "conversion to a mesh cancelled"

    def __init__(self, model, options: dict):
        self.model, self.options = model, options
        super().__init__()

    def compute(self, progress):
        return api.to_mesh(self.model, progress=progress, **self.options)

    @property
    def mesh(self):
        """core.mesh.PolygonMesh once done."""
        return self.result


class SLIM_OT_to_mesh(ModalJobOperator, bpy.types.Operator):
    """Polygonize the active SLIM surface into a new mesh object (the SLIM object is kept)"""

    bl_idname = "object.slim_to_mesh"
    bl_label = "Convert to Mesh"
    bl_options = {'UNDO'}  # no redo panel: see ModalJobOperator

    resolution: FloatProperty(
        name="Resolution", default=defaults.MESH_RESOLUTION, min=1e-6, soft_min=1e-3, soft_max=0.05,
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

    _source_name: str = ""

    @classmethod
    def poll(cls, context):
        return active_slim_poll(cls, context, "Select a SLIM surface to convert", "Converting needs Object Mode")

    def _start(self, context) -> MeshJob | None:
        obj = context.active_object
        self._source_name = obj.name
        try:
            model = api.model_of(obj)
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot convert '{obj.name}': {exc}")
            return None
        options = {"resolution": self.resolution, "relative": self.relative, "adaptive": self.adaptive}
        return MeshJob(model, options)

    def status_text(self, text: str) -> str:
        return f"Converting '{self._source_name}' to a mesh: {text}"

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
        obj = api.add_mesh_to_scene(context, result, f"{source.name}_mesh")
        obj.matrix_world = source.matrix_world.copy()
        self.report({'INFO'}, f"Converted '{source.name}': {len(result.vertices):,} vertices, "
                              f"{len(result.faces):,} triangles in {result.stats.get('seconds', 0.0):.2f} s")
        return {'FINISHED'}


class VIEW3D_MT_slim(bpy.types.Menu):
    bl_idname = "VIEW3D_MT_slim"
    bl_label = "SLIM"

    def draw(self, _context):
        self.layout.operator(SLIM_OT_to_mesh.bl_idname, icon='MESH_DATA').dialog = True
        self.layout.operator("object.slim_update_render_geometry", icon='FILE_REFRESH')
        self.layout.operator("object.slim_crop", icon='MOD_BOOLEAN')


def menu_object_slim(self, _context):
    self.layout.menu(VIEW3D_MT_slim.bl_idname)


CLASSES = (SLIM_OT_to_mesh, VIEW3D_MT_slim)
