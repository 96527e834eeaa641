"""Object > Fit SLIM Surface: fit the selected mesh or point cloud.

The fit (api.fit, the call a script makes: one ordinary fit, or for a big
scan tiles on threads, docs/SCALING.md) is pure numpy, so it runs in a
worker thread while a modal timer keeps the UI alive: progress in the status
bar and the window's progress cursor, Esc cancels (the progress callback raises
SlimCancelled inside the fitter). Blender data is read before the thread
starts and written after it ends, both on the main thread, and the new
object is one undo step. Without a UI (scripts, `blender -b`) execute()
fits synchronously.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from .. import api
from ..core import defaults
from ..core.errors import SlimCancelled, SlimError
from . import datablock, scene
from .background_job import ModalJobOperator, WorkerJob
from .prefs import get_preferences

DEGREE_ITEMS = (('1', "Linear", "Planes only"), ('2', "Quadric", "Up to quadrics"), ('3', "Cubic", "Up to cubics"))


class FitJob(WorkerJob):
    """One fit in a worker thread; the main thread polls it."""

    thread_name = "slim-fit"
    cancelled_message = "fit cancelled"

    def __init__(self, points, normals, faces, options: dict, colors=None):
        self.points, self.normals, self.faces, self.options = points, normals, faces, options
        self.colors = colors
        super().__init__()

    def compute(self, progress):
        # A big scan is fitted in tiles on `workers` (threads inside Blender:
        # parallel.process_pool_reason), the same nodes as one by one.
        options = dict(self.options)
        workers = options.pop("workers", None) or None
        return api.fit(self.points, normals=self.normals, faces=self.faces, colors=self.colors,
                       progress=progress, workers=workers, **options)

    @property
    def model(self):
        return self.result


class SLIM_OT_fit(ModalJobOperator, bpy.types.Operator):
    """Fit a SLIM surface to the active mesh or point cloud (a new object)"""

    bl_idname = "object.slim_fit"
    bl_label = "Fit SLIM Surface"
    bl_options = {'UNDO'}  # no redo panel: see ModalJobOperator

    tolerance: FloatProperty(
        name="Tolerance", default=defaults.FIT_TOLERANCE, min=1e-6, precision=5, step=0.01,
        description="Largest allowed fit error (when not given: the add-on preference, relative)",
    )
    relative: BoolProperty(
        name="Relative to Size", default=True,
        description="Tolerance as a fraction of the bounding-box diagonal (else in object units)",
    )
    max_degree: EnumProperty(name="Max Degree", default=str(defaults.FIT_MAX_DEGREE), items=DEGREE_ITEMS)
    workers: IntProperty(name="Workers", default=0, min=0, max=256,
                         description="Threads that fit a big scan's tiles at once (0: every core)")
    hide_source: BoolProperty(name="Hide Source", default=True,
                              description="Hide the fitted object, which would cover the surface")

    _source_name: str = ""

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None or obj.type not in {'MESH', 'POINTCLOUD'} or datablock.is_slim_object(obj):
            cls.poll_message_set("Select a mesh or point cloud to fit")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Fitting needs Object Mode")
            return False
        return True

    def prepare_dialog(self, context) -> None:
        self.fit_options(context)  # the preference's tolerance, shown in the dialog

    def fit_options(self, context) -> dict:
        if not self.properties.is_property_set("tolerance"):
            self.tolerance = get_preferences(context).default_tolerance
            if not self.properties.is_property_set("relative"):
                self.relative = True
        return {"tolerance": self.tolerance, "relative": self.relative, "max_degree": int(self.max_degree),
                "workers": int(self.workers)}

    def _start(self, context) -> FitJob | None:
        obj = context.active_object
        points, normals, faces, colors = scene.scan_arrays_of(context, obj)
        if len(points) == 0:
            self.report({'ERROR'}, f"Cannot fit '{obj.name}': it has no vertices")
            return None
        self._source_name = obj.name
        return FitJob(points, normals, faces, self.fit_options(context), colors)

    def status_text(self, text: str) -> str:
        return f"Fitting SLIM surface to '{self._source_name}': {text}"

    # ---------------------------------------------------------------- result
    def _finish(self, context, job: FitJob):
        if isinstance(job.error, SlimCancelled):
            self.report({'WARNING'}, "SLIM fit cancelled")
            return {'CANCELLED'}
        if isinstance(job.error, SlimError):
            self.report({'ERROR'}, f"Cannot fit '{self._source_name}': {job.error}")
            return {'CANCELLED'}
        if job.error is not None:
            raise job.error
        source = bpy.data.objects.get(self._source_name)
        if source is None:
            self.report({'ERROR'}, f"'{self._source_name}' was deleted during the fit")
            return {'CANCELLED'}
        try:
            obj = api.add_to_scene(context, job.model, f"{source.name}_slim")
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot fit '{source.name}': {exc}")
            return {'CANCELLED'}
        obj.matrix_world = source.matrix_world.copy()
        if self.hide_source:
            source.hide_set(True)
        self.report({'INFO'}, f"Fitted '{source.name}': {len(job.model)} SLIM nodes")
        return {'FINISHED'}


def menu_object(self, _context):
    self.layout.separator()
    self.layout.operator(SLIM_OT_fit.bl_idname, icon='MESH_ICOSPHERE').dialog = True


CLASSES = (SLIM_OT_fit,)
