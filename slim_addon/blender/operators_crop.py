"""Object > SLIM > Crop SLIM: keep (or remove) the part of the active SLIM
surface that meets a region, in one undo step.

The region is another selected object's bounds box (its matrix_world and
bound_box), a selected closed mesh object (evaluated, so modifiers count),
or a box at the 3D cursor (oriented by the cursor's rotation, of the size
the dialog asks). It is built in world space and taken into the SLIM
object's own (model) space by the inverse of its matrix_world, then
core/model/crop.py decides per leaf. The result is written through
datablock.write_model_to_mesh, which bumps slim_version and drops the
render rows, so the viewport caches and the render geometry go stale.
A crop of a scan is quick (vectorised numpy), so it runs synchronously.
"""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatVectorProperty

from .. import api
from ..core.errors import SlimError
from ..core.defaults import CROP_BOX_SIZE
from ..core.model.crop import BoxRegion, MeshRegion
from . import datablock
from .polls import active_slim_poll

REGIONS = (
    ('BOUNDS', "Object Bounds", "The bounds box of the other selected object"),
    ('MESH', "Selected Mesh", "The other selected object's closed mesh (evaluated, with its modifiers)"),
    ('CURSOR', "3D Cursor Box", "A box at the 3D cursor, turned with the cursor's rotation"),
)
MODES = (
    ('KEEP', "Keep Inside", "Keep the nodes whose support meets the region"),
    ('REMOVE', "Remove Inside", "Remove the nodes whose support meets the region"),
)


def _region_object(context, obj):
    """The one other selected object, or an error text."""
    others = [o for o in context.selected_objects if o != obj]
    if not others:
        return None, "select a region object besides the SLIM surface (or use the 3D cursor box)"
    if len(others) > 1:
        return None, f"select one region object besides the SLIM surface, not {len(others)}"
    return others[0], ""


def bounds_region(other) -> BoxRegion:
    """The world-space box of an object's bound_box."""
    corners = np.array([tuple(c) for c in other.bound_box], dtype=np.float64)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    local = np.eye(4)
    local[:3, :3] = np.diag(0.5 * (hi - lo))
    local[:3, 3] = 0.5 * (lo + hi)
    try:
        return BoxRegion(np.array(other.matrix_world, dtype=np.float64) @ local)
    except SlimError as exc:
        raise SlimError(f"the bounds of '{other.name}': {exc}") from None


def mesh_region(context, other) -> MeshRegion:
    """The world-space triangles of an object's evaluated mesh."""
    if other.type != 'MESH' or datablock.is_slim_object(other):
        raise SlimError(f"'{other.name}' is not a mesh object: a mesh region needs a closed mesh")
    evaluated = other.evaluated_get(context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        tris = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tris)
    finally:
        evaluated.to_mesh_clear()
    m = np.array(other.matrix_world, dtype=np.float64)
    try:
        return MeshRegion(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3], tris.reshape(-1, 3))
    except SlimError as exc:
        raise SlimError(f"mesh '{other.name}': {exc}") from None


def cursor_region(context, size) -> BoxRegion:
    scale = np.eye(4)
    scale[:3, :3] = np.diag(0.5 * np.asarray(size, dtype=np.float64))
    return BoxRegion(np.array(context.scene.cursor.matrix, dtype=np.float64) @ scale)


class SLIM_OT_crop(bpy.types.Operator):
    """Keep or remove the part of the active SLIM surface that meets a box or a closed mesh"""

    bl_idname = "object.slim_crop"
    bl_label = "Crop SLIM"
    bl_options = {'REGISTER', 'UNDO'}

    region: EnumProperty(name="Region", items=REGIONS, default='BOUNDS',
                         description="What the crop keeps or removes")
    mode: EnumProperty(name="Mode", items=MODES, default='KEEP')
    size: FloatVectorProperty(
        name="Cursor Box Size", size=3, subtype='XYZ_LENGTH', default=(CROP_BOX_SIZE,) * 3, min=1e-6,
        description="Side lengths of the box at the 3D cursor (Region: 3D Cursor Box)",
    )

    @classmethod
    def poll(cls, context):
        return active_slim_poll(cls, context, "Make a SLIM surface the active object", "Cropping needs Object Mode")

    def invoke(self, context, _event):
        obj = context.active_object
        if self.region != 'CURSOR' and not [o for o in context.selected_objects if o != obj]:
            self.region = 'CURSOR'  # nothing else selected: the cursor is the region at hand
        return context.window_manager.invoke_props_dialog(self)

    def draw(self, _context):
        layout = self.layout
        layout.prop(self, "region")
        layout.prop(self, "mode", expand=True)
        if self.region == 'CURSOR':
            layout.prop(self, "size")

    def execute(self, context):
        obj = context.active_object
        if not datablock.is_slim_object(obj):
            self.report({'ERROR'}, "No SLIM surface is active: make one the active object")
            return {'CANCELLED'}
        if obj.data.library is not None:
            self.report({'ERROR'}, f"'{obj.name}' is linked from a library: make it local to crop it")
            return {'CANCELLED'}
        try:
            world = self._world_region(context, obj)
            if isinstance(world, str):
                self.report({'ERROR'}, f"Cannot crop '{obj.name}': {world}")
                return {'CANCELLED'}
            to_model = np.array(obj.matrix_world, dtype=np.float64)
            if abs(np.linalg.det(to_model[:3, :3])) < 1e-300:
                self.report({'ERROR'}, f"Cannot crop '{obj.name}': its transform has a zero scale")
                return {'CANCELLED'}
            region = world.transformed(np.linalg.inv(to_model))
            model = api.model_of(obj)
            cropped, report = api.crop(model, region, keep_inside=self.mode == 'KEEP')
        except SlimError as exc:
            self.report({'ERROR'}, f"Cannot crop '{obj.name}': {exc}")
            return {'CANCELLED'}
        datablock.write_model_to_mesh(obj.data, cropped)
        obj.update_tag()
        kept = "kept" if self.mode == 'KEEP' else "left"
        self.report({'INFO'}, f"Cropped '{obj.name}': {kept} {report.nodes_after:,} of {report.nodes_before:,} "
                              f"nodes ({report.leaves_after:,} of {report.leaves_before:,} leaves)")
        return {'FINISHED'}

    def _world_region(self, context, obj):
        if self.region == 'CURSOR':
            return cursor_region(context, self.size)
        other, problem = _region_object(context, obj)
        if other is None:
            return problem
        return bounds_region(other) if self.region == 'BOUNDS' else mesh_region(context, other)


CLASSES = (SLIM_OT_crop,)
