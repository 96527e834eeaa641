"""The real viewport (a Blender GUI under Xvfb): install the extension zip
(argv[1]), import the torus sample, put a cube partly in front of it, frame
the view, and capture the screen in perspective and orthographic views.
With `--composite-only` (argv[2]) the session ends there; otherwise it
goes on with the modal fit, Apply Transform and the panels.

For the test to judge the pixels it also writes, per view, the SLIM
renderer's own mask and depth for the region (what the add-on composited)
and the cube's depth from an exact ray-box intersection, both in region
pixels, and where the region lies on the screen. Also: frame selected on the
SLIM object, and a screenshot with overlays for the docs.
"""

import os
import sys

import bpy
import numpy as np
from mathutils import Euler

import blender_side

MODULE = "bl_ext.user_default.slim_surfaces"
SAMPLE = os.path.join(os.environ["SLIM_REPO"], "sample_models", "torus.slim")
CUBE_LOCATION = (0.95, -0.35, 0.0)
CUBE_HALF = 0.32
TORUS_COLOR = (0.9, 0.25, 0.15)
CUBE_COLOR = (0.1, 0.8, 0.15, 1.0)


def view3d():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return window, area, region, area.spaces.active


def cube_depth(rv3d, view, width, height):
    """(H, W) depth of the cube per region pixel (row 0 at the top) along the
    view matrix `view`'s axis, inf on misses."""
    inv = np.linalg.inv(np.array(rv3d.perspective_matrix))
    x = (np.arange(width) + 0.5) / width * 2 - 1
    y = 1 - (np.arange(height) + 0.5) / height * 2
    nx, ny = np.meshgrid(x, y)

    def unproject(z):
        p = np.stack([nx, ny, np.full_like(nx, z), np.ones_like(nx)], -1) @ inv.T
        return p[..., :3] / p[..., 3:]

    near, far = unproject(-1.0), unproject(1.0)
    d = far - near
    lo = np.array(CUBE_LOCATION) - CUBE_HALF
    hi = np.array(CUBE_LOCATION) + CUBE_HALF
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - near) / d, (hi - near) / d
    t_enter = np.nanmax(np.minimum(t0, t1), axis=-1)
    t_exit = np.nanmin(np.maximum(t0, t1), axis=-1)
    hit = (t_enter <= t_exit) & (t_exit >= 0)
    point = near + np.clip(t_enter, 0, None)[..., None] * d
    depth = -(point @ view[:3, :3].T + view[:3, 3])[..., 2]
    return np.where(hit, depth, np.inf)


def capture(name, window, region, space):
    from importlib import import_module

    viewport = import_module(MODULE + ".slim_addon.blender.viewport")
    cache = viewport.CACHE
    renderer = cache.renderer() if cache.has_renderer else None
    buffers = renderer.read_buffers() if renderer is not None and renderer.last_stats else None
    blender_side.screenshot(name)
    w, h = region.width, region.height
    rv3d = space.region_3d
    # The view the passes ran with (orthographic views get a positive near).
    view, _ = viewport.positive_near(np.array(rv3d.view_matrix), np.array(rv3d.window_matrix))
    data = {"cube_depth": cube_depth(rv3d, view, w, h)}
    if buffers is not None and buffers["mask"].shape == (h, w):
        data["slim_mask"] = buffers["mask"]
        data["slim_depth"] = buffers["depth"]
    np.savez_compressed(blender_side.out_path(name + ".npz"), **data)
    # Region rows counted from the screen's top.
    return {"region": [region.x, window.height - region.y - h, w, h], "has_buffers": "slim_mask" in data,
            "stats": renderer.last_stats and {k: renderer.last_stats[k] for k in ("nodes", "drawn_nodes")}}


COARSE_RENDER_RESOLUTION = 0.02  # of the diagonal (2K triangles, error 0.01: about 2 s)

def steps():
    yield 0.5
    result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                                      enable_on_install=True)
    report = {"blender": bpy.app.version_string, "install": sorted(result)}
    window, area, region, space = view3d()
    scene = bpy.context.scene
    cube = bpy.data.objects["Cube"]
    cube.location = CUBE_LOCATION
    cube.scale = (CUBE_HALF,) * 3
    cube.color = CUBE_COLOR
    bpy.ops.import_scene.slim(filepath=SAMPLE)
    torus = bpy.context.view_layer.objects.active
    torus.color = (*TORUS_COLOR, 1.0)  # what the Object colour mode shows, on the preview as on meshes
    # The render-mesh keeper works in the background after every change: a
    # coarse mesh keeps it from competing with these checks for the CPU
    # (render meshes have their own GUI test in tests/test_render_geometry.py);
    # the mesh Blender draws under the preview is within its error of the
    # surface, the depth bias (viewport_look.py) is as small.
    torus.slim.render_resolution = COARSE_RENDER_RESOLUTION
    report["torus"] = [torus.name, torus.slim.node_count, torus.display_type]

    # Frame selected on the SLIM object: the view centres on its bounds.
    space.region_3d.view_location = (5.0, 5.0, 5.0)
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.view3d.view_selected()
    yield 1.0  # the view animates towards the selection
    report["framed_location"] = list(space.region_3d.view_location)
    report["framed_distance"] = space.region_3d.view_distance

    # A clean, known look: flat object colours, no overlays.
    shading = space.shading
    shading.type = 'SOLID'
    shading.light = 'FLAT'
    shading.color_type = 'OBJECT'
    space.overlay.show_overlays = False
    space.show_gizmo = False  # the navigation gizmo's red X would look like the surface
    space.show_region_toolbar = False  # and so would the toolbar's orange active-tool icon
    rv3d = space.region_3d
    rv3d.view_location = (0.3, 0.0, 0.0)
    rv3d.view_rotation = Euler((1.15, 0.0, 0.55)).to_quaternion()
    rv3d.view_distance = 4.2
    for projection in ("PERSP", "ORTHO"):
        rv3d.view_perspective = projection
        yield 1.5
        report[projection] = capture(f"view_{projection.lower()}", window, region, space)
    if "--composite-only" in sys.argv:  # a lane that checks the draw handler's compositing alone
        report["gpu"] = blender_side.gpu_info()
        blender_side.write_json("result.json", report)
        return

    # For the docs: the default look, overlays on, the torus selected.
    rv3d.view_perspective = 'PERSP'
    shading.light = 'STUDIO'
    shading.color_type = 'MATERIAL'
    space.overlay.show_overlays = True
    space.show_gizmo = True
    space.show_region_toolbar = True
    yield 1.5
    blender_side.screenshot("overlays")
    report["overlays_region"] = [region.x, window.height - region.y - region.height, region.width, region.height]

    # Object > Fit SLIM Surface as the menu runs it: a dialog with the options
    # first (nothing starts), then its OK (execute with `confirmed`) runs the
    # fit modally, in a worker thread while the UI keeps drawing: a new object.
    bpy.ops.mesh.primitive_torus_add(location=(0.0, 0.0, 2.5), major_segments=48, minor_segments=24)
    with bpy.context.temp_override(window=window, area=area, region=region):
        dialog = bpy.ops.object.slim_fit('INVOKE_DEFAULT', dialog=True)
    yield 0.5
    report["fit_dialog"] = {
        "result": sorted(dialog),
        "modal_operators": [op.bl_idname for op in getattr(window, "modal_operators", [])],
        "objects": sorted(o.name for o in bpy.data.objects),
    }
    with bpy.context.temp_override(window=window, area=area, region=region):
        started = bpy.ops.object.slim_fit('EXEC_DEFAULT', confirmed=True, tolerance=0.004)
    modal = [op.bl_idname for op in getattr(window, "modal_operators", [])]
    yield from blender_side.wait_until(lambda: "Torus_slim" in bpy.data.objects)
    fitted = bpy.data.objects.get("Torus_slim")
    if fitted is not None:
        fitted.slim.render_resolution = COARSE_RENDER_RESOLUTION
    report["fit_modal"] = {"started": sorted(started), "modal_operators": modal,
                           "node_count": fitted.slim.node_count if fitted else 0,
                           "source_hidden": bpy.data.objects["Torus"].hide_get()}
    # Apply Transform on a SLIM object in the UI: the handler bakes the move into the arrays.
    datablock = __import__(MODULE + ".slim_addon.blender.datablock", fromlist=["model_from_object"])
    report["apply"] = {}
    if fitted is not None:
        before = float(datablock.model_from_object(fitted).centers[:, 2].mean())
        for obj in bpy.context.selected_objects:
            obj.select_set(False)
        fitted.select_set(True)
        bpy.context.view_layer.objects.active = fitted
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
        yield 1.0
        fitted = bpy.data.objects["Torus_slim"]
        report["apply"] = {"z_shift": float(datablock.model_from_object(fitted).centers[:, 2].mean()) - before,
                           "location": list(fitted.location)}

    # The SLIM sidebar tab and the Object properties panel, with live stats.
    bpy.context.view_layer.objects.active = bpy.data.objects["torus"]
    space.show_region_ui = True
    sidebar = next(r for r in area.regions if r.type == 'UI')
    try:
        sidebar.active_panel_category = "SLIM"
    except (AttributeError, TypeError):
        pass
    yield 1.5
    # The panel's draw code in a real layout (a popup gives one at once; a
    # failing draw prints a traceback, which the test looks for).
    panels = __import__(MODULE + ".slim_addon.blender.panels", fromlist=["SLIM_PT_object"])
    drawn = []

    def draw_panel(menu, context):
        panels.SLIM_PT_object.draw(menu, context)
        drawn.append(True)

    bpy.context.window_manager.popup_menu(draw_panel, title="SLIM Surface")
    yield 1.0
    blender_side.screenshot("panel")
    report["panel_drawn"] = bool(drawn)
    viewport = __import__(MODULE + ".slim_addon.blender.viewport", fromlist=["stats_for"])
    stats = viewport.stats_for(bpy.data.objects["torus"])
    report["panel_stats"] = {"nodes": stats.nodes, "leaves": stats.leaves, "drawn_nodes": stats.drawn_nodes,
                             "frames": stats.frames,
                             "ms": stats.ms, "error": stats.error}
    # The panel follows the viewport: zooming out changes the LOD cut, and the
    # Properties editor's SLIM panel is redrawn with the new count without
    # any event of its own.
    for properties in (a for a in window.screen.areas if a.type == 'PROPERTIES'):
        properties.spaces.active.context = 'OBJECT'
    torus = bpy.data.objects["torus"]
    torus.slim.use_lod = True
    torus.slim.lod_error_pixels = 1.0
    shown = []
    draw_stats = panels.draw_stats

    def spy(layout, obj):
        draw_stats(layout, obj)
        shown.append(viewport.stats_for(obj).drawn_nodes)

    panels.draw_stats = spy
    try:
        yield 1.0
        rv3d.view_distance *= 6.0
        # No event of ours follows the zoom: the panel must catch up by itself.
        # A frame can take seconds on a loaded llvmpipe, hence a limit, not a fixed wait.
        yield from blender_side.wait_until(
            lambda: shown and shown[-1] == viewport.stats_for(torus).drawn_nodes < 800, limit=20.0)
    finally:
        panels.draw_stats = draw_stats
    report["panel_follows"] = {"shown": shown[-1] if shown else None, "redraws": len(shown),
                               "drawn_nodes": viewport.stats_for(torus).drawn_nodes}
    report["gpu"] = blender_side.gpu_info()
    blender_side.write_json("result.json", report)


blender_side.run_gui_steps(steps)
