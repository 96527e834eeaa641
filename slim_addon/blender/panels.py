"""The SLIM panel, in Object properties and as a 3D view sidebar tab."""

from __future__ import annotations

import bpy

from . import datablock, render_geometry, viewport


def draw_settings(layout, obj) -> None:
    settings = obj.slim
    layout.use_property_split = True
    layout.use_property_decorate = False
    col = layout.column()
    col.prop(settings, "shading")
    row = col.row()
    row.active = settings.shading == 'studio'
    row.prop(settings, "color")
    col.separator()
    col.prop(settings, "use_lod")
    sub = col.column()
    sub.active = settings.use_lod
    sub.prop(settings, "lod_mode")
    sub.prop(settings, "lod_error_pixels" if settings.lod_mode == 'error' else "lod_radius_pixels")
    sub.prop(settings, "lod_freeze")
    col.separator()
    col.prop(settings, "show_support_spheres")


def draw_stats(layout, obj) -> None:
    col = layout.column(align=True)
    stats = viewport.stats_for(obj)
    leaves = f" ({stats.leaves:,} leaves)" if stats.leaves else ""
    col.label(text=f"Nodes: {obj.slim.node_count:,}{leaves}")
    fit = datablock.fit_metadata(obj.data)
    outliers = fit.get("outliers") or {}
    if outliers.get("points"):
        fate = "dropped" if outliers.get("dropped") else "kept"
        col.label(text=f"Outliers: {outliers['points']:,} points in {outliers.get('clusters', 0):,} clusters ({fate})")
    worst = fit.get("worst_leaf") or {}
    if "error" in worst and "centre" in worst:
        where = ", ".join(f"{v:.3g}" for v in worst["centre"])
        col.label(text=f"Worst leaf error: {worst['error']:.3g} at ({where})")
    if stats.error:
        col.label(text=stats.error, icon='ERROR')
    elif stats.frames:
        col.label(text=f"Drawn nodes: {stats.drawn_nodes:,}")
        if stats.occluded:
            col.label(text=f"Hidden behind the scene: {stats.occluded:,} nodes not drawn")
        col.label(text=f"Draw: {stats.ms:.1f} ms per frame")
        col.label(text="Last frame: from the cache (composite only)" if stats.cached else "Last frame: drawn")
    else:
        col.label(text="Not drawn yet")


def draw_render_geometry(layout, obj) -> None:
    """Render resolution and what the render mesh holds (or that it is out of date)."""
    mesh = obj.data
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(obj.slim, "render_resolution", text="Render Resolution")
    info = layout.column(align=True)
    if obj.slim.render_resolution <= 0.0:
        info.label(text="Automatic: the render mesher's default")
    if render_geometry.is_current(mesh, render_geometry.setting_of(render_geometry.users_of(mesh))):
        faces = len(mesh.polygons)
        error = float(mesh.get(datablock.PROP_RENDER_ERROR, 0.0))
        seconds = float(mesh.get(datablock.PROP_RENDER_SECONDS, 0.0))
        info.label(text=f"Render mesh: {faces:,} triangles ({seconds:.1f} s)")
        info.label(text=f"Expected error: {error:.3g} units")
    else:
        info.label(text="Render mesh out of date: the next render or save updates it", icon='INFO')
    layout.operator("object.slim_update_render_geometry", icon='FILE_REFRESH')


class _SlimPanel:
    bl_label = "SLIM Surface"

    @classmethod
    def poll(cls, context):
        return datablock.is_slim_object(context.object)

    def draw(self, context):
        obj = context.object
        draw_settings(self.layout, obj)
        box = self.layout.box()
        draw_stats(box, obj)
        draw_render_geometry(self.layout.box(), obj)
        row = self.layout.row(align=True)
        row.operator("export_scene.slim", icon='EXPORT')
        row.operator("slim.render_preview", text="Render Preview", icon='RENDER_STILL')
        self.layout.operator("object.slim_to_mesh", icon='MESH_DATA').dialog = True


class SLIM_PT_object(_SlimPanel, bpy.types.Panel):
    bl_idname = "SLIM_PT_object"
    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "object"


class SLIM_PT_sidebar(_SlimPanel, bpy.types.Panel):
    bl_idname = "SLIM_PT_sidebar"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "SLIM"

    @classmethod
    def poll(cls, context):
        return context.object is not None and (
            datablock.is_slim_object(context.object) or context.object.type in {'MESH', 'POINTCLOUD'})

    def draw(self, context):
        if datablock.is_slim_object(context.object):
            return super().draw(context)
        col = self.layout.column()
        col.label(text=f"'{context.object.name}' is not a SLIM surface")
        col.operator("object.slim_fit", icon='MESH_ICOSPHERE').dialog = True
        col.operator("import_scene.slim", icon='IMPORT')


CLASSES = (SLIM_PT_object, SLIM_PT_sidebar)
