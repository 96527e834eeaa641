"""A SLIM object behaves like a mesh in the real 3D view (issue 15): the
torus sample with current render geometry, a green cube partly under its
ring, the top orthographic view. The script captures screens and records
what Blender did; tests/test_blender_gui_object.py judges the pixels:

- clicks: on the ring (selects), in the hole beside the origin (does not),
  box select over the ring (selects) and inside the hole (does not);
- the selection outline in the theme's colour around the silhouette;
- Flat lighting with the Object, Material and Single colours: the preview
  shows the colour Blender shows on the mesh (captured with the preview's
  draw handler off), Studio lighting close to it;
- the preview's normal colours cover the pure green mesh at every pixel
  inside the silhouette (the depth bias);
- MatCap and X-ray: the view shows them (the render mesh, as Blender draws
  it), X-ray with the cube under the ring showing through;
- local view of the cube alone leaves the SLIM object out;
- Wireframe and Material Preview show Blender's drawing of the render mesh
  (wires; EEVEE's shading of the material), the preview standing aside;
- the Attribute colour mode shows a coloured model's node colours (the
  render mesh's colour attribute): a torus red on its left, blue on its right;
- the Alt+B clipping region: set in the top view over the left half, then
  orbited, so the cut runs across the rays: the preview draws the exact
  surface cut, and the matrices and planes are recorded for the reference
  ray caster.
"""

import os
import sys

import bpy
from mathutils import Euler, Vector

import blender_side

MODULE = "bl_ext.user_default.slim_surfaces"
SAMPLE = os.path.join(os.environ["SLIM_REPO"], "sample_models", "torus.slim")
RENDER_RESOLUTION = 0.02  # of the diagonal: 2K triangles, ~2 s
CUBE_LOCATION = (1.0, 0.0, -1.0)  # under the ring (seen from the top): behind it
CUBE_HALF = 0.3
OBJECT_COLOR = (0.5, 0.1, 0.7, 1.0)  # far from the theme's orange outline
MATERIAL_COLOR = (0.2, 0.4, 0.9, 1.0)
SINGLE_COLOR = (0.9, 0.7, 0.1)
RING_POINT = (-1.0, 0.3, 0.0)  # on the ring, away from the cube
HOLE_POINT = (0.22, 0.1, 0.0)  # in the hole, beside the origin's dot
OBLIQUE_VIEW = (0.95, 0.0, 0.6)  # Euler XYZ (radians) of the orbited view
ATTRIBUTE_LEFT, ATTRIBUTE_RIGHT = (0.8, 0.05, 0.05), (0.05, 0.1, 0.8)  # linear node colours, x < 0 / x > 0


def view3d():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return window, area, region, area.spaces.active


def region_xy(region, rv3d, point):
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    xy = location_3d_to_region_2d(region, rv3d, Vector(point))
    return [int(round(xy.x)), int(round(xy.y))]


def steps():
    yield 0.5
    bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
    from importlib import import_module

    viewport = import_module(MODULE + ".slim_addon.blender.viewport")
    window, area, region, space = view3d()
    override = dict(window=window, area=area, region=region)
    cube = bpy.data.objects["Cube"]
    cube.location, cube.scale, cube.color = CUBE_LOCATION, (CUBE_HALF,) * 3, (0.1, 0.8, 0.15, 1.0)
    bpy.ops.import_scene.slim(filepath=SAMPLE)
    torus = bpy.context.view_layer.objects.active
    torus.slim.render_resolution = RENDER_RESOLUTION
    with bpy.context.temp_override(**override):
        bpy.ops.object.slim_update_render_geometry()
    torus.color = OBJECT_COLOR
    report = {"display": [torus.display_type, torus.show_bounds], "faces": len(torus.data.polygons)}
    shading = space.shading
    shading.type, shading.light, shading.color_type = 'SOLID', 'FLAT', 'OBJECT'
    space.overlay.show_floor = space.overlay.show_axis_x = space.overlay.show_axis_y = False
    space.overlay.show_cursor = False
    rv3d = space.region_3d
    rv3d.view_perspective = 'ORTHO'
    rv3d.view_rotation = (1.0, 0.0, 0.0, 0.0)  # top
    with bpy.context.temp_override(**override):
        bpy.ops.view3d.view_selected()
    yield 1.5
    report["region"] = [region.x, window.height - region.y - region.height, region.width, region.height]
    report["ring"] = region_xy(region, rv3d, RING_POINT)
    report["ring_right"] = region_xy(region, rv3d, (-RING_POINT[0], RING_POINT[1], RING_POINT[2]))
    report["hole"] = region_xy(region, rv3d, HOLE_POINT)
    report["origin"] = region_xy(region, rv3d, (0.0, 0.0, 0.0))
    report["cube"] = region_xy(region, rv3d, CUBE_LOCATION)

    # Clicks and box select, each from nothing selected.
    def select(kind, xy):
        bpy.ops.object.select_all(action='DESELECT')
        with bpy.context.temp_override(**override):
            if kind == "click":
                bpy.ops.view3d.select(location=tuple(xy))
            elif kind == "circle":
                bpy.ops.view3d.select_circle(x=xy[0], y=xy[1], radius=6, mode='SET')
            else:
                bpy.ops.view3d.select_box(xmin=xy[0] - 6, xmax=xy[0] + 6, ymin=xy[1] - 6, ymax=xy[1] + 6,
                                          mode='SET')
        return torus.select_get()

    report["selects"] = {f"{kind}_{where}": select(kind, report[where])
                         for kind in ("click", "box") for where in ("ring", "hole")}
    # Circle select in Object Mode goes by object origins, for meshes too.
    report["selects"].update({f"circle_{where}": select("circle", report[where]) for where in ("origin", "ring")})
    bpy.ops.object.select_all(action='DESELECT')
    torus.select_set(True)
    bpy.context.view_layer.objects.active = torus
    theme = bpy.context.preferences.themes[0].view_3d
    report["theme_active"] = list(theme.object_active)[:3]

    def capture(name, preview=True):
        if preview:
            viewport.add_draw_handler()
        else:
            viewport.remove_draw_handler()
        blender_side.redraw_all()
        yield 0.8
        stats = viewport.stats_for(torus)
        report.setdefault("frames", {})[name] = stats.frames
        blender_side.screenshot(name)

    yield from capture("flat_object")
    yield from capture("flat_object_mesh", preview=False)
    torus.select_set(False)  # colours without the outline from here on
    bpy.context.view_layer.objects.active = None
    material = bpy.data.materials.new("SlimBlue")
    material.diffuse_color = MATERIAL_COLOR
    torus.data.materials.append(material)
    shading.color_type = 'MATERIAL'
    yield from capture("flat_material")
    yield from capture("flat_material_mesh", preview=False)
    shading.color_type, shading.single_color = 'SINGLE', SINGLE_COLOR
    yield from capture("flat_single")
    yield from capture("flat_single_mesh", preview=False)
    shading.light, shading.color_type = 'STUDIO', 'MATERIAL'
    yield from capture("studio_material")
    yield from capture("studio_material_mesh", preview=False)
    shading.light = 'MATCAP'
    yield from capture("matcap")
    shading.light = 'FLAT'
    shading.show_xray = True
    yield from capture("xray")
    shading.show_xray = False
    yield from capture("flat_material_again")
    # Local view (numpad /) of the cube alone: the SLIM object is not drawn.
    bpy.ops.object.select_all(action='DESELECT')
    cube.select_set(True)
    with bpy.context.temp_override(**override):
        bpy.ops.view3d.localview(frame_selected=False)
    report["local_view"] = space.local_view is not None
    yield from capture("local_cube")
    with bpy.context.temp_override(**override):
        bpy.ops.view3d.localview(frame_selected=False)
    report["local_view_after"] = space.local_view is not None
    cube.select_set(False)
    # Alt+B around the left half of the view: the right half is cut away.
    with bpy.context.temp_override(**override):
        bpy.ops.view3d.clip_border(xmin=0, xmax=report["origin"][0], ymin=0, ymax=region.height)
    report["clipped"] = rv3d.use_clip_planes
    yield from capture("clipped")
    # Orbit with the region on: it stays put in the world, so the cut now
    # runs across the rays, and the inside shows through it.
    cube.hide_set(True)
    rv3d.view_rotation = Euler(OBLIQUE_VIEW).to_quaternion()
    yield from capture("clipped_oblique")
    yield from capture("clipped_oblique_mesh", preview=False)
    report["oblique"] = {"clip_planes": [list(p) for p in rv3d.clip_planes],
                         "view_matrix": [list(r) for r in rv3d.view_matrix],
                         "window_matrix": [list(r) for r in rv3d.window_matrix],
                         "view_location": list(rv3d.view_location),
                         "object_matrix": [list(r) for r in torus.matrix_world],
                         "backface_culling": shading.show_backface_culling}
    rv3d.use_clip_planes = False
    rv3d.view_rotation = (1.0, 0.0, 0.0, 0.0)
    cube.hide_set(False)
    # The exact surface wins over its own mesh at every pixel: the add-on's
    # normal colours (blue >= 0.5 facing the view) over a pure green mesh.
    material.diffuse_color = (0.0, 1.0, 0.0, 1.0)
    torus.slim.shading = 'normal'
    yield from capture("normal_over_green")
    # Wireframe and Material Preview: Blender's drawing of the render mesh
    # (the preview stands aside; its frame count must not move).
    torus.slim.shading = 'studio'
    material.diffuse_color = MATERIAL_COLOR
    shading.type = 'WIREFRAME'
    yield from capture("wireframe")
    # One viewport sample: EEVEE stops redrawing after its first (on
    # llvmpipe each of the default 16 took the cores from everything else).
    bpy.context.scene.eevee.taa_samples = 1
    shading.type = 'MATERIAL'
    yield from capture("material_preview")
    # EEVEE compiles its shaders over the first frames (5.2: many seconds,
    # with no job to wait on): until the ring shows, up to 90 s.
    x, top, _, h = report["region"]
    ring_xy = (x + report["ring"][0], top + h - 1 - report["ring"][1])
    hole_xy = (x + report["hole"][0], top + h - 1 - report["hole"][1])
    waited = 0.0
    while waited < 90.0:
        ring = blender_side.screen_pixel("material_preview", *ring_xy)
        hole = blender_side.screen_pixel("material_preview", *hole_xy)
        if sum(abs(a - b) for a, b in zip(ring, hole)) > 30:
            break
        yield 1.0
        waited += 1.0
        yield from capture("material_preview")
    report["eevee_compile_wait"] = waited
    shading.type, shading.light = 'SOLID', 'FLAT'
    # Scan colours in the Attribute colour mode: the torus with its left half
    # red and its right half blue, as a fit of a coloured scan gives.
    model_io = import_module(MODULE + ".slim_addon.core.formats.model_io")
    model = model_io.load_model(SAMPLE)
    model.colors = [ATTRIBUTE_LEFT if x < 0 else ATTRIBUTE_RIGHT for x in model.centers[:, 0]]
    coloured_path = os.path.join(os.environ["SLIM_OUT"], "coloured_torus.slim")
    model_io.save_model(model, coloured_path)
    torus.hide_set(True)
    bpy.ops.import_scene.slim(filepath=coloured_path)
    coloured = bpy.context.view_layer.objects.active
    coloured.slim.render_resolution = RENDER_RESOLUTION
    with bpy.context.temp_override(**override):
        bpy.ops.object.slim_update_render_geometry()
    coloured.select_set(False)
    bpy.context.view_layer.objects.active = None
    report["attribute_layers"] = [a.name for a in coloured.data.color_attributes]
    shading.color_type = 'VERTEX'
    yield from capture("attribute")
    report["attribute_frames"] = viewport.stats_for(coloured).frames
    report["colors"] = {"object": OBJECT_COLOR[:3], "material": MATERIAL_COLOR[:3], "single": SINGLE_COLOR,
                        "attribute_left": ATTRIBUTE_LEFT, "attribute_right": ATTRIBUTE_RIGHT}
    report["version"] = bpy.app.version_string
    blender_side.write_json("report", report)


blender_side.run_gui_steps(steps)
