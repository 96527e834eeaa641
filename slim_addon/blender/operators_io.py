"""File > Import / Export > SLIM (.slim, .slim2t) and drag and drop."""

from __future__ import annotations

import os
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper, poll_file_object_drop

from ..core import io as slim_io
from ..core.errors import SlimError, SlimInputError
from ..core.model import SlimModel
from ..core.polynomial import N_COEFFS, monomial_basis
from . import datablock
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
                models.append((path, slim_io.load_model(path)))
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
            obj = datablock.object_from_model(context, model, Path(path).stem)
            obj.slim.shading = shading
            created.append(obj)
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

    @property
    def filename_ext(self):
        return ".slim2t" if self.file_format == 'SLIM2T' else ".slim"

    @classmethod
    def poll(cls, context):
        if not datablock.is_slim_object(context.active_object):
            cls.poll_message_set("The active object is not a SLIM surface")
            return False
        return True

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = bpy.path.clean_name(context.active_object.name) + self.filename_ext
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        obj = context.active_object
        depsgraph = context.evaluated_depsgraph_get()
        obj_eval = obj.evaluated_get(depsgraph)
        try:
            model = datablock.model_from_object(obj_eval)
            if self.use_world_coordinates:
                model = model_in_world(model, np.array(obj_eval.matrix_world, dtype=np.float64),
                                       enclose=self.non_uniform_scale == 'ENCLOSE', name=obj.name)
            path = bpy.path.ensure_ext(bpy.path.abspath(self.filepath), self.filename_ext)
            slim_io.save_model(model, path)
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot export '{obj.name}': {exc}")
            return {'CANCELLED'}
        except OSError as exc:
            self.report({'ERROR'}, f"Cannot export '{obj.name}': {exc.strerror or exc}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported '{obj.name}' ({len(model)} nodes) to {path}")
        return {'FINISHED'}


# ------------------------------------------------ world-coordinate transform
# Sample points for re-expressing a cubic after a linear change of variables:
# 64 points of a 4^3 grid are unisolvent for the 20 monomials and well
# conditioned, so coefficients = values @ pinv is exact to rounding.
_GRID = np.stack(np.meshgrid(*[np.array([-1.0, -1 / 3, 1 / 3, 1.0])] * 3, indexing="ij"), -1).reshape(-1, 3)
_GRID_PINV = np.linalg.pinv(monomial_basis(_GRID))
SIMILARITY_TOLERANCE = 1e-5  # Blender matrices are float32


def compose_linear(coeffs: np.ndarray, degrees: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """Coefficients of g(L v) for every node's g, as exact as rounding allows;
    terms above each node's degree are exactly zero."""
    values = coeffs @ monomial_basis(_GRID @ linear.T).T  # (N, 64) = g(L v_k)
    out = values @ _GRID_PINV.T
    for degree, count in N_COEFFS.items():
        out[degrees == degree, count:] = 0.0
    return out


def model_in_world(model: SlimModel, matrix: np.ndarray, enclose: bool = False, name: str = "object") -> SlimModel:
    """The model under the affine map x -> A x + b of a 4x4 world matrix.

    A similarity (uniform scale, rotation, mirror) is exact: centres move,
    radii scale and each local polynomial is composed with the rotation.
    Any other linear part maps support spheres to ellipsoids; with `enclose`
    each node keeps its exact zero set inside a sphere of radius
    sigma_max * r, else SlimInputError says what to do."""
    matrix = np.asarray(matrix, dtype=np.float64)
    linear, offset = matrix[:3, :3], matrix[:3, 3]
    if not np.all(np.isfinite(matrix)) or np.any(matrix[3] != (0, 0, 0, 1)):
        raise SlimInputError(f"'{name}' has a non-affine or non-finite world matrix")
    sigma = np.linalg.svd(linear, compute_uv=False)
    if sigma[-1] <= 1e-12 * max(sigma[0], 1e-300):
        raise SlimInputError(f"'{name}' has zero scale on some axis; nothing to export")
    diag = linear[0, 0]
    if diag > 0 and np.array_equal(linear, np.eye(3) * diag):
        return model.transformed(float(diag), offset)  # keeps coefficients bit for bit
    similarity = sigma[0] - sigma[-1] <= SIMILARITY_TOLERANCE * sigma[0]
    if not similarity and not enclose:
        raise SlimInputError(
            f"'{name}' has non-uniform scale or shear (axis scales "
            f"{', '.join(f'{s:.4g}' for s in sigma)}): SLIM support spheres cannot be transformed exactly. "
            "Export in model coordinates, or choose Non-Uniform Scale > Enclose Supports")
    scale = float(np.mean(sigma)) if similarity else float(sigma[0])
    out = model.copy()
    out.centers = model.centers @ linear.T + offset
    out.radii = model.radii * scale
    out.errors = model.errors * scale
    # u = (x - c) / r and u' = (A x + b - c') / r' give u = (r'/r) A^-1 u'.
    out.coeffs = compose_linear(model.coeffs, model.degrees, scale * np.linalg.inv(linear))
    return out.validate()


# -------------------------------------------------------------------- menus
def menu_import(self, _context):
    self.layout.operator(SLIM_OT_import.bl_idname, text="SLIM Surface (.slim, .slim2t)")


def menu_export(self, _context):
    self.layout.operator(SLIM_OT_export.bl_idname, text="SLIM Surface (.slim, .slim2t)")


CLASSES = (SLIM_OT_import, SLIM_FH_import, SLIM_OT_export)
