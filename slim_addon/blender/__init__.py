"""Blender glue: data block, operators, panels, draw handler, GPU passes.

The single place where classes, menus, the draw handler, the file handler,
`Object.slim` and the app handlers (sync.py writes moved carriers back,
viewport.py's cache follows the data, render_geometry.py keeps the render
meshes current before renders and saves) are registered; unregister() undoes
them in reverse order."""

import bpy
from bpy.app.handlers import persistent

from . import (datablock, operators_crop, operators_fit, operators_io, operators_mesh, operators_render, panels, prefs,
               props, render_geometry, sync, viewport)

CLASSES = (
    prefs.SlimAddonPreferences,
    props.SlimObjectSettings,
    *operators_io.CLASSES,
    *operators_fit.CLASSES,
    *operators_mesh.CLASSES,
    *operators_crop.CLASSES,
    *operators_render.CLASSES,
    *panels.CLASSES,
)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(CLASSES)

MENUS = (
    (bpy.types.TOPBAR_MT_file_import, operators_io.menu_import),
    (bpy.types.TOPBAR_MT_file_export, operators_io.menu_export),
    (bpy.types.VIEW3D_MT_object, operators_fit.menu_object),
    (bpy.types.VIEW3D_MT_object, operators_mesh.menu_object_slim),
)


@persistent
def _sync_carriers(scene, depsgraph):
    sync.on_depsgraph_update(scene, depsgraph)


@persistent
def _update_viewport_cache(_scene, depsgraph):
    viewport.CACHE.on_depsgraph_update(depsgraph)


@persistent
def _keep_render_geometry(_scene, depsgraph):
    render_geometry.KEEPER.on_depsgraph_update(depsgraph)


@persistent
def _render_pre(scene, *args):
    render_geometry.on_render_pre(scene, *args)


@persistent
def _save_pre(*args):
    render_geometry.on_save_pre(*args)


@persistent
def _on_file_or_undo(*_args):
    # Undo and file loads replace every datablock: cached arrays may be stale.
    viewport.CACHE.invalidate()


@persistent
def _migrate_display(*_args):
    datablock.migrate_display(bpy.data.objects)


# In order: carriers are written back before the viewport cache looks at the update.
APP_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _sync_carriers),
    (bpy.app.handlers.depsgraph_update_post, _update_viewport_cache),
    (bpy.app.handlers.depsgraph_update_post, _keep_render_geometry),
    (bpy.app.handlers.render_pre, _render_pre),
    (bpy.app.handlers.save_pre, _save_pre),
    (bpy.app.handlers.load_post, _on_file_or_undo),
    (bpy.app.handlers.load_post, _migrate_display),
    (bpy.app.handlers.undo_post, _on_file_or_undo),
    (bpy.app.handlers.redo_post, _on_file_or_undo),
)


def register():
    _register_classes()
    bpy.types.Object.slim = bpy.props.PointerProperty(type=props.SlimObjectSettings)
    for menu, function in MENUS:
        menu.append(function)
    for handlers, function in APP_HANDLERS:
        if function not in handlers:
            handlers.append(function)
    viewport.add_draw_handler()


def unregister():
    viewport.remove_draw_handler()
    render_geometry.KEEPER.stop()
    render_geometry.MESHES.clear()
    for handlers, function in reversed(APP_HANDLERS):
        if function in handlers:
            handlers.remove(function)
    for menu, function in reversed(MENUS):
        menu.remove(function)
    del bpy.types.Object.slim
    _unregister_classes()
    viewport.CACHE.free()
