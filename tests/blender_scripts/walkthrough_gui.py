"""A new user's walkthrough in the real UI (Blender 4.3 GUI under Xvfb), one
screenshot per step, for docs/WALKTHROUGH.md (tools/make_screenshots.py)
and tests/test_walkthrough.py.

argv[1]: the extension zip. Steps: install it (Preferences > Get
Extensions), import the torus sample (and, with a cube half inside it, the
README's viewport picture), import the blob scan and fit it
(tolerance 3e-3 of the diagonal, as the demo), normal shading, a zoomed-out
view with level of detail, Convert to Mesh; then save walkthrough.blend with
the camera framing the fit. In `blender -b` (argv: ZIP --render BLEND) the
same script installs the zip, opens that file and runs slim.render_preview
into walkthrough_render.png, writing render.json.

Per step NAME it writes NAME.png / NAME.ppm (the whole screen), NAME.npz
(the SLIM renderer's mask for the 3D view region, when a SLIM object was
drawn) and an entry in result.json: where the 3D view and the sidebar are
on the screen, the objects, and the panel's live stats.
"""

import importlib
import os
import sys

import bpy
import numpy as np
from mathutils import Euler, Vector

import blender_side

MODULE = "bl_ext.user_default.slim_surfaces"
REPO = os.environ["SLIM_REPO"]
TORUS = os.path.join(REPO, "sample_models", "torus.slim")
SCAN = os.path.join(REPO, "sample_models", "blob_scan.ply")
FIT_TOLERANCE = 3e-3  # of the scan's diagonal: the demo's value
SCAN_X, FIT_X, MESH_X = -1.15, 1.15, 3.45  # side by side along x
LOD_DISTANCE, LOD_ERROR_PIXELS = 14.0, 1.0  # far enough, coarse enough, for a visibly smaller cut
VIEWPORT_CUBE_LOCATION, VIEWPORT_CUBE_HALF = (0.95, -0.35, 0.0), 0.32  # half inside the ring
REDRAW_WAIT = 2.0  # seconds: the GPU passes on llvmpipe take a few frames to settle
report = {"blender": bpy.app.version_string, "shots": {}}


def addon(name):
    return importlib.import_module(f"{MODULE}.slim_addon.blender.{name}")


def main_window():
    return bpy.context.window_manager.windows[0]


def area_of(window, kind):
    return next((a for a in window.screen.areas if a.type == kind), None)


def view3d():
    window = main_window()
    area = area_of(window, 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return window, area, region, area.spaces.active


def screen_rect(window, region):
    """[x, top, width, height] of a region in screenshot pixels (row 0 at the top)."""
    return [region.x, window.height - region.y - region.height, region.width, region.height]


def make_active(obj):
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def stats_of(obj):
    stats = addon("viewport").stats_for(obj)
    return {"nodes": stats.nodes, "drawn_nodes": stats.drawn_nodes, "frames": stats.frames,
            "error": stats.error}


def shot(name, slim=None, **extra):
    """Capture the screen as NAME, with the facts the test checks."""
    window, area, region, space = view3d()
    entry = {"view_region": screen_rect(window, region), **extra}
    sidebar = next(r for r in area.regions if r.type == 'UI')
    if space.show_region_ui:
        entry["sidebar"] = screen_rect(window, sidebar)
        entry["sidebar_category"] = getattr(sidebar, "active_panel_category", None)
    cache = addon("viewport").CACHE
    renderer = cache.renderer() if cache.has_renderer else None
    if slim is not None:
        entry["slim"] = {"name": slim.name, "stats": stats_of(slim),
                         "screen_center": blender_side.view3d_screen_position(
                             slim.matrix_world @ (0.125 * sum((Vector(c) for c in slim.bound_box), Vector())))}
        if renderer is not None and renderer.last_stats:
            buffers = renderer.read_buffers()
            mask = buffers["mask"]
            if mask.shape == (region.height, region.width):
                np.savez_compressed(blender_side.out_path(name + ".npz"), mask=mask,
                                    color=buffers["color"][..., :3].astype(np.float32))
                entry["slim"]["mask_pixels"] = int(mask.sum())
    blender_side.screenshot(name, png=True)  # published (tools/make_screenshots.py)
    report["shots"][name] = entry


def tidy_screen():
    """A big 3D view: no timeline at the bottom, the Properties editor on
    the Object tab."""
    window = main_window()
    timeline = next((a for a in window.screen.areas if a.type == 'DOPESHEET_EDITOR'), None)
    if timeline is not None:
        with bpy.context.temp_override(window=window, area=timeline):
            bpy.ops.screen.area_close()
    properties = area_of(window, 'PROPERTIES')
    if properties is not None:
        properties.spaces.active.context = 'OBJECT'


class XDisplay:
    """libX11 through ctypes, for input the UI cannot be given from Python
    (Xvfb has no XTest): `with XDisplay() as x:` opens the display, flushes
    and closes it afterwards; x.lib, x.display, x.root."""

    def __enter__(self):
        import ctypes

        lib = self.lib = ctypes.CDLL("libX11.so.6")
        lib.XOpenDisplay.restype = ctypes.c_void_p
        lib.XDefaultRootWindow.argtypes = [ctypes.c_void_p]
        lib.XDefaultRootWindow.restype = ctypes.c_ulong
        lib.XFlush.argtypes = lib.XCloseDisplay.argtypes = [ctypes.c_void_p]
        self.display = lib.XOpenDisplay(None)
        if not self.display:
            raise RuntimeError("cannot open the X display")
        self.root = lib.XDefaultRootWindow(self.display)
        return self

    def __exit__(self, *exc):
        self.lib.XFlush(self.display)
        self.lib.XCloseDisplay(self.display)


def warp_pointer(x, y):
    """Move the X pointer to window pixel (x, y) (from the bottom left, as
    Blender counts), as moving the mouse there would."""
    import ctypes

    with XDisplay() as x11:
        x11.lib.XWarpPointer.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_ulong] + [ctypes.c_int] * 2 + \
            [ctypes.c_uint] * 2 + [ctypes.c_int] * 2
        x11.lib.XWarpPointer(x11.display, 0, x11.root, 0, 0, 0, 0, int(x), int(main_window().height - 1 - y))


def press_key(name):
    """Press and release the key `name` (an X keysym name, e.g. "Return")
    in Blender's windows, as typing it would (XSendEvent)."""
    import ctypes

    class XKeyEvent(ctypes.Structure):
        _fields_ = [("type", ctypes.c_int), ("serial", ctypes.c_ulong), ("send_event", ctypes.c_int),
                    ("display", ctypes.c_void_p), ("window", ctypes.c_ulong), ("root", ctypes.c_ulong),
                    ("subwindow", ctypes.c_ulong), ("time", ctypes.c_ulong), ("x", ctypes.c_int),
                    ("y", ctypes.c_int), ("x_root", ctypes.c_int), ("y_root", ctypes.c_int),
                    ("state", ctypes.c_uint), ("keycode", ctypes.c_uint), ("same_screen", ctypes.c_int),
                    ("pad", ctypes.c_long * 24)]  # an XEvent is a 24-long union

    ulong_p = ctypes.POINTER(ctypes.c_ulong)
    with XDisplay() as x11:
        lib = x11.lib
        lib.XStringToKeysym.restype = ctypes.c_ulong
        lib.XKeysymToKeycode.argtypes = [ctypes.c_void_p, ctypes.c_ulong]
        lib.XSendEvent.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int, ctypes.c_long,
                                   ctypes.POINTER(XKeyEvent)]
        lib.XQueryTree.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ulong_p, ulong_p, ctypes.POINTER(ulong_p),
                                   ctypes.POINTER(ctypes.c_uint)]
        # No window manager on Xvfb, so no focus to rely on: Blender's windows are the root's children.
        parent, root_ret, children, count = ctypes.c_ulong(), ctypes.c_ulong(), ulong_p(), ctypes.c_uint()
        lib.XQueryTree(x11.display, x11.root, ctypes.byref(root_ret), ctypes.byref(parent), ctypes.byref(children),
                       ctypes.byref(count))
        windows = [children[i] for i in range(count.value)]
        keycode = lib.XKeysymToKeycode(x11.display, lib.XStringToKeysym(name.encode()))
        for event_type, mask in ((2, 1), (3, 2)):  # KeyPress / KeyPressMask, KeyRelease / KeyReleaseMask
            for target in windows:
                event = XKeyEvent(type=event_type, display=x11.display, window=target, root=x11.root,
                                  keycode=keycode, same_screen=1)
                lib.XSendEvent(x11.display, target, 1, mask, ctypes.byref(event))


def widen_right_column(pixels):
    """Drag the edge between the 3D view and the Outliner/Properties column
    to the left, so the Properties editor's labels fit. Area edits need the
    pointer off every region: it goes onto the edge first."""
    window, area, _, _ = view3d()
    edge_x, middle_y = area.x + area.width, area.y + area.height // 2
    warp_pointer(edge_x + 1, middle_y)
    yield 0.5
    with bpy.context.temp_override(window=window):
        bpy.ops.screen.area_move(x=edge_x + 1, y=middle_y, delta=-pixels)
    warp_pointer(area.x + 40, area.y + 40)  # back over the 3D view, away from the surface


def scroll_properties_to_end():
    """Scroll the Object tab down (as the mouse wheel does) to the add-on's
    panel, which comes after Blender's own."""
    window = main_window()
    properties = area_of(window, 'PROPERTIES')
    region = next(r for r in properties.regions if r.type == 'WINDOW')
    with bpy.context.temp_override(window=window, area=properties, region=region):
        for _ in range(40):
            bpy.ops.view2d.scroll_down(deltay=60)


def show_sidebar_tab(category="SLIM"):
    """Open the 3D view's sidebar on `category` (its tabs exist once it has drawn)."""
    _, area, _, space = view3d()
    space.show_region_ui = True
    yield 1.0
    sidebar = next(r for r in area.regions if r.type == 'UI')
    try:
        sidebar.active_panel_category = category
    except (AttributeError, TypeError, ValueError) as exc:
        report.setdefault("notes", []).append(f"sidebar tab {category!r} not set: {exc}")


def hide_sidebar():
    view3d()[3].show_region_ui = False


def frame(center, rotation, distance, shift=0.0):
    """Look at `center` from `distance`; `shift` moves the view to the right
    (in view units) so the objects sit left of the sidebar."""
    rv3d = view3d()[3].region_3d
    rv3d.view_rotation = Euler(rotation).to_quaternion()
    rv3d.view_location = Vector(center) + shift * (rv3d.view_rotation @ Vector((1.0, 0.0, 0.0)))
    rv3d.view_distance = distance


def settle():
    """Two redraws: the viewport updates the live stats as it draws, the
    panels show them on the next redraw."""
    yield REDRAW_WAIT
    yield 0.5


def wait_for_object(name, limit=60.0):
    if not (yield from blender_side.wait_until(lambda: name in bpy.data.objects, limit)):
        raise RuntimeError(f"no object {name!r} after {limit} s")


def steps():
    window, area, region, space = view3d()
    # 1. Install: what Edit > Preferences > Get Extensions > Install from Disk does.
    result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                                      enable_on_install=True)
    report["install"] = sorted(result)
    report["enabled"] = MODULE in bpy.context.preferences.addons
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    tidy_screen()
    preferences = bpy.context.preferences
    preferences.active_section = 'EXTENSIONS'
    preferences.extensions.use_online_access_handled = True  # "Continue Offline"
    repo_index = next(i for i, r in enumerate(preferences.extensions.repos) if r.module == "user_default")
    bpy.ops.extensions.package_show_set(pkg_id="slim_surfaces", repo_index=repo_index)  # expand its row
    with bpy.context.temp_override(window=window):
        bpy.ops.screen.userpref_show()
    yield 1.0
    # Offline, the remote repository shows an alert; its X button dismisses it.
    preferences_window = bpy.context.window_manager.windows[-1]
    with bpy.context.temp_override(window=preferences_window):
        bpy.ops.extensions.status_clear_errors()
    yield REDRAW_WAIT
    report["windows_with_preferences"] = len(bpy.context.window_manager.windows)
    shot("walkthrough_install", installed=sorted(a.module for a in preferences.addons if "slim" in a.module))
    for other in list(bpy.context.window_manager.windows)[1:]:
        with bpy.context.temp_override(window=other):
            bpy.ops.wm.window_close()
    yield 0.5

    # 2. File > Import > SLIM Surface: the torus sample, and its panel in
    # Properties > Object (a wider Properties editor, scrolled down to it).
    bpy.ops.import_scene.slim('EXEC_DEFAULT', True, filepath=TORUS)
    torus = bpy.context.view_layer.objects.active
    frame((0.0, 0.0, 0.0), (1.1, 0.0, 0.6), 5.0)
    yield from widen_right_column(180)
    yield 0.5
    scroll_properties_to_end()
    yield from settle()
    shot("walkthrough_import", slim=torus, node_count=torus.slim.node_count, display_type=torus.display_type)

    # 2b. The README's first picture (docs/blender_viewport.png): the torus
    # with a cube half inside its ring, the 3D view alone, no sidebar.
    bpy.ops.mesh.primitive_cube_add(size=2 * VIEWPORT_CUBE_HALF, location=VIEWPORT_CUBE_LOCATION)
    cube = bpy.context.view_layer.objects.active
    make_active(torus)
    hide_sidebar()
    frame((0.0, 0.0, 0.0), (1.05, 0.0, 0.55), 4.6)
    # Seconds after the import the keeper has made the render mesh: Blender
    # then draws it under the preview (display 'TEXTURED'), and the outline
    # follows the silhouette instead of the bounds box.
    report["viewport_render_mesh"] = (yield from blender_side.wait_until(lambda: torus.display_type == 'TEXTURED',
                                                                         60.0))
    yield from settle()
    shot("walkthrough_viewport", slim=torus, cube=cube.name, display_type=torus.display_type)
    bpy.data.objects.remove(cube)
    bpy.data.objects.remove(torus)

    # 3. File > Import > Stanford PLY (the blob scan), then Object > Fit SLIM Surface.
    bpy.ops.wm.ply_import(filepath=SCAN, forward_axis='Y', up_axis='Z')
    scan = bpy.context.view_layer.objects.active
    scan.location.x = SCAN_X
    # The menu item opens a dialog, its tolerance prefilled from the add-on's
    # Default Fit Tolerance (Preferences > Add-ons > SLIM Surfaces).
    bpy.context.preferences.addons[MODULE].preferences.default_tolerance = FIT_TOLERANCE
    make_active(scan)
    view_rect = screen_rect(window, region)
    warp_pointer(region.x + region.width // 2, region.y + region.height // 2)  # where the dialog opens
    yield 0.3
    with bpy.context.temp_override(window=window, area=area, region=region):
        dialog = bpy.ops.object.slim_fit('INVOKE_DEFAULT', dialog=True, hide_source=False)
    yield from settle()
    shot("walkthrough_fit_dialog", dialog=sorted(dialog), view_rect=view_rect,
         modal=[op.bl_idname for op in getattr(window, "modal_operators", [])],
         objects=sorted(o.name for o in bpy.data.objects))
    press_key("Return")  # the dialog's OK: the fit starts, modal
    yield 0.5
    started = ["RUNNING_MODAL"] if any(op.bl_idname == "OBJECT_OT_slim_fit"
                                       for op in getattr(window, "modal_operators", [])) else []
    report["fit_started"] = sorted(started)
    report["fit_modal"] = [op.bl_idname for op in getattr(window, "modal_operators", [])]
    yield from wait_for_object(scan.name + "_slim")
    fitted = bpy.data.objects[scan.name + "_slim"]
    model = addon("datablock").model_from_object(fitted)
    fitted.location.x = FIT_X
    make_active(fitted)
    yield from show_sidebar_tab("SLIM")
    frame((0.0, 0.0, 0.0), (1.25, 0.0, 0.25), 9.0, shift=1.05)
    yield from settle()
    shot("walkthrough_fit", slim=fitted, scan={"name": scan.name, "vertices": len(scan.data.vertices),
                                               "dimensions": list(scan.dimensions)},
         fitted_nodes=fitted.slim.node_count, fitted_leaves=int(model.is_leaf.sum()),
         fit={k: model.metadata["fit"].get(k) for k in ("tolerance_option", "relative", "input_points",
                                                         "seconds", "leaves_over_tolerance")})

    # 4. Shading: Normal (model-space normals as colours), in the Properties panel.
    hide_sidebar()
    fitted.slim.shading = 'normal'
    frame((FIT_X, 0.0, 0.0), (1.25, 0.0, 0.25), 5.0)
    scroll_properties_to_end()
    yield from settle()
    shot("walkthrough_shading", slim=fitted, shading=fitted.slim.shading)

    # 5. Level of detail: far away, a coarser threshold, the drawn cut's support spheres.
    fitted.slim.shading = 'studio'
    fitted.slim.lod_error_pixels = LOD_ERROR_PIXELS
    fitted.slim.show_support_spheres = True
    frame((FIT_X, 0.0, 0.0), (1.25, 0.0, 0.25), LOD_DISTANCE)
    yield from settle()
    shot("walkthrough_lod", slim=fitted, lod_error_pixels=fitted.slim.lod_error_pixels)
    fitted.slim.show_support_spheres = False
    fitted.slim.lod_error_pixels = 0.1

    # 6. Object > SLIM > Convert to Mesh (also the panel's button), next to the SLIM object.
    with bpy.context.temp_override(window=window, area=area, region=region):
        started = bpy.ops.object.slim_to_mesh('INVOKE_DEFAULT')
    report["convert_started"] = sorted(started)
    yield from wait_for_object(fitted.name + "_mesh")
    mesh = bpy.data.objects[fitted.name + "_mesh"]
    mesh.location.x = MESH_X
    frame(((SCAN_X + MESH_X) / 2, 0.0, 0.0), (1.25, 0.0, 0.25), 10.5)
    yield from settle()
    shot("walkthrough_mesh", slim=fitted, mesh={"name": mesh.name, "vertices": len(mesh.data.vertices),
                                                 "faces": len(mesh.data.polygons), "dimensions": list(mesh.dimensions),
                                                 "screen_center": blender_side.view3d_screen_position(
                                                     mesh.matrix_world.translation)},
         shading_type=space.shading.type)

    # 7. The scene for `blender -b`: the camera frames the SLIM object.
    camera = bpy.data.objects["Camera"]
    camera.location = (FIT_X + 3.2, -5.6, 2.6)
    direction = Vector((FIT_X, 0.0, 0.0)) - camera.location
    camera.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()
    bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y = 1200, 800
    blend = blender_side.out_path("walkthrough.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    report["blend"] = blend
    report["slim_objects"] = [o.name for o in bpy.data.objects if o.slim.node_count]
    blender_side.write_json("result.json", report)


def render_in_background(extension_zip, blend):
    """`blender -b`: install the extension, open the walkthrough's file and
    render the camera's view of its SLIM objects with slim.render_preview."""
    result = bpy.ops.extensions.package_install_files(filepath=extension_zip, repo="user_default",
                                                      enable_on_install=True)
    bpy.ops.wm.open_mainfile(filepath=blend)
    image = blender_side.out_path("walkthrough_render.png")
    rendered = bpy.ops.slim.render_preview(filepath=image, transparent=False)
    scene = bpy.context.scene
    blender_side.write_json("render.json", {
        "install": sorted(result), "result": sorted(rendered), "image": image,
        "size": [scene.render.resolution_x, scene.render.resolution_y],
        "slim_objects": [o.name for o in scene.objects if o.slim.node_count]})


if bpy.app.background:
    render_in_background(sys.argv[1], sys.argv[sys.argv.index("--render") + 1])
else:
    blender_side.run_gui_steps(steps)
