"""File > Import / Export > SLIM (.slim, .slim2t) and drag and drop."""

from __future__ import annotations

import os
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper, poll_file_object_drop

from .. import api
from ..core.errors import SlimError
from ..core.model import SlimModel
from ..gpu.transforms import model_in_world
from .polls import active_slim_poll
from .prefs import get_preferences

EXTENSIONS = (".slim", ".slim2t")
FILTER_GLOB = ";".join(f"*{ext}" for ext in EXTENSIONS)


# ------------------------------------------------------------------- import
class SLIM_OT_import(bpy.types.Operator, ImportHelper):
    """Import SLIM surfaces (.slim, .slim2t) as SLIM objects"""

    bl_idname = "import_scene.slim"
    bl_label = "Import SLIM"
    bl_options = {'REGISTER', 'UNDO', 'PRESET'}

    filename_ext = ".slim"
    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    def invoke(self, context, event):
        # Drag and drop fills directory + files: confirm instead of browsing.
        if self.directory and len(self.files) and hasattr(ImportHelper, "invoke_popup"):
            return self.invoke_popup(context)
        return ImportHelper.invoke(self, context, event)

    def paths(self) -> list[str]:
        names = [f.name for f in self.files if f.name]
        if names:
            return [os.path.join(self.directory, name) for name in names]
        return [self.filepath] if self.filepath else []

    def execute(self, context):
        paths = self.paths()
        if not paths:
            self.report({'ERROR'}, "Import SLIM: no file given")
            return {'CANCELLED'}
        # Read everything before touching bpy.data: a bad file imports nothing.
        models, problems = [], []
        for path in paths:
            try:
                models.append((path, api.load(path)))
            except SlimError as exc:
                problems.append(str(exc))
        if problems:
            for message in problems:
                self.report({'ERROR'}, f"Cannot import: {message}")
            return {'CANCELLED'}
        try:
            objects = create_objects(context, models)
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot import: {exc}")
            return {'CANCELLED'}
        total = sum(len(m) for _, m in models)
        self.report({'INFO'}, f"Imported {len(objects)} SLIM object(s), {total} nodes")
        return {'FINISHED'}


def create_objects(context, models: list[tuple[str, SlimModel]]) -> list:
    """One SLIM object per (path, model); all or none."""
    shading = get_preferences(context).default_shading
    created = []
    try:
        for path, model in models:
            created.append(api.add_to_scene(context, model, Path(path).stem, shading))
    except BaseException:
        for obj in created:
            mesh = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.meshes.remove(mesh)
        raise
    for obj in created:
        obj.select_set(True)
    return created


class SLIM_FH_import(bpy.types.FileHandler):
    bl_idname = "SLIM_FH_import"
    bl_label = "SLIM Surface"
    bl_import_operator = "import_scene.slim"
    bl_file_extensions = ";".join(EXTENSIONS)

    @classmethod
    def poll_drop(cls, context):
        return poll_file_object_drop(context)


# ------------------------------------------------------------------- export
FORMAT_ITEMS = (
    ('SLIM', "SLIM (.slim)", "Native format: exact float64 arrays, any degree"),
    ('SLIM2T', "slim2t (.slim2t)", "The SLIM viewer's format (degree 2 at most, float32)"),
)
NON_UNIFORM_ITEMS = (
    ('REFUSE', "Refuse", "Cancel the export when the object has non-uniform scale or shear"),
    ('ENCLOSE', "Enclose Supports",
     "Transform each node's polynomial exactly and grow its support sphere to contain the "
     "transformed support (the blend between nodes changes slightly)"),
)


class SLIM_OT_export(bpy.types.Operator, ExportHelper):
    """Export the active SLIM object to a .slim or .slim2t file"""

    bl_idname = "export_scene.slim"
    bl_label = "Export SLIM"
    bl_options = {'REGISTER', 'PRESET'}

    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    file_format: EnumProperty(name="Format", items=FORMAT_ITEMS, default='SLIM')
    use_world_coordinates: BoolProperty(
        name="World Coordinates", default=False,
        description="Apply the object's world transform (location, rotation, scale, parents) to the nodes",
    )
    non_uniform_scale: EnumProperty(
        name="Non-Uniform Scale", items=NON_UNIFORM_ITEMS, default='REFUSE',
        description="What to do in world coordinates when the transform is not a similarity",
    )
    reduce_cubics: BoolProperty(
        name="Reduce Cubics", default=False,
        description="slim2t only: replace each cubic node by its best quadric on its support (the format "
                    "and the authors' viewer hold quadrics only) and report the largest added error. "
                    "Off: a model with cubic nodes is refused; refit with Max Degree 2 for an exact one",
    )

    @property
    def filename_ext(self):
        return ".slim2t" if self.file_format == 'SLIM2T' else ".slim"

    @classmethod
    def poll(cls, context):
        return active_slim_poll(cls, context, "The active object is not a SLIM surface")

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = bpy.path.clean_name(context.active_object.name) + self.filename_ext
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        obj = context.active_object
        depsgraph = context.evaluated_depsgraph_get()
        obj_eval = obj.evaluated_get(depsgraph)
        reduction = None
        try:
            model = api.model_of(obj_eval)
            if self.file_format == 'SLIM2T' and self.reduce_cubics:
                # In model coordinates, where the fit tolerance it is measured in holds.
                model, reduction = _reduce_with_progress(context, model)
            if self.use_world_coordinates:
                model = model_in_world(model, np.array(obj_eval.matrix_world, dtype=np.float64),
                                       enclose=self.non_uniform_scale == 'ENCLOSE', name=obj.name)
            path = bpy.path.ensure_ext(bpy.path.abspath(self.filepath), self.filename_ext)
            warnings = api.save(model, path)
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot export '{obj.name}': {exc}")
            return {'CANCELLED'}
        except OSError as exc:
            self.report({'ERROR'}, f"Cannot export '{obj.name}': {exc.strerror or exc}")
            return {'CANCELLED'}
        for warning in warnings:
            self.report({'WARNING'}, f"'{obj.name}': {warning}")
        if reduction is not None and reduction.nodes:
            self.report({'WARNING'}, f"'{obj.name}': {reduction.summary()}")
        self.report({'INFO'}, f"Exported '{obj.name}' ({len(model)} nodes) to {path}")
        return {'FINISHED'}


def _reduce_with_progress(context, model: SlimModel):
    """api.reduce_cubics with the window manager's progress
    indicator (a blocking step of the export: seconds for thousands of
    cubic nodes)."""
    wm = context.window_manager
    wm.progress_begin(0, 100)
    try:
        return api.reduce_cubics(model, progress=lambda fraction, _message: wm.progress_update(int(100 * fraction)))
    finally:
        wm.progress_end()


# -------------------------------------------------------------------- menus
def menu_import(self, _context):
    self.layout.operator(SLIM_OT_import.bl_idname, text="SLIM Surface (.slim, .slim2t)")


def menu_export(self, _context):
    self.layout.operator(SLIM_OT_export.bl_idname, text="SLIM Surface (.slim, .slim2t)")


CLASSES = (SLIM_OT_import, SLIM_FH_import, SLIM_OT_export)
