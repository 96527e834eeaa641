"""Render geometry in the real UI (Blender 4.3 under Xvfb).

Measures on which thread F12 runs the render_pre handler, and checks the UI
path that keeps render meshes current from the main thread: after an import
the keeper (render_geometry.KEEPER, a debounced timer with a worker thread)
makes the render mesh current; after a resolution change it does again; then
F12 ('INVOKE_DEFAULT', the render job) renders the red sphere. Writes
result.json and render.png for tests/test_render_geometry.py.
"""

import threading
import time

import bpy

import blender_side
from slim_integration import import_file, load_addon, sample

addon = load_addon("repo")
rg = __import__(f"{addon.package}.blender.render_geometry", fromlist=["KEEPER"])
out = {"blender": bpy.app.version_string, "render_pre_main_thread": []}


def record_thread(*_args):
    out["render_pre_main_thread"].append(threading.current_thread() is threading.main_thread())


def current(obj):
    return rg.is_current(obj.data, rg.setting_of([obj]))


def steps():
    yield 1.0
    for other in list(bpy.data.objects):  # the start file's cube, camera and light
        bpy.data.objects.remove(other)
    bpy.app.handlers.render_pre.append(record_thread)
    bpy.context.preferences.view.render_display_type = 'NONE'
    scene = bpy.context.scene
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == 'VIEW_3D')
    with bpy.context.temp_override(window=window, area=area):
        obj = import_file(sample("sphere.slim"))
    obj.slim.render_resolution = 0.05
    obj.hide_set(True)  # no GPU preview frames to wait for (seconds each on a loaded llvmpipe); F12 still renders it
    mat = bpy.data.materials.new("red")
    mat.diffuse_color = (0.8, 0.02, 0.02, 1.0)
    obj.data.materials.append(mat)
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0.0, -7.0, 0.0), (1.5707963, 0.0, 0.0)
    scene.camera = cam
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.color_type = 'MATERIAL'
    scene.display.shading.light = 'FLAT'
    scene.view_settings.view_transform = 'Standard'
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.render.resolution_percentage = 100
    start = time.perf_counter()
    blender_side.write_json("progress.json", {**out, "step": "imported", "keeper": repr(vars(rg.KEEPER))})
    out["keeper_after_import"] = yield from blender_side.wait_until(lambda: current(obj), limit=60)
    blender_side.write_json("progress.json", {**out, "step": "keeper 1", "keeper": repr(vars(rg.KEEPER))})
    out["keeper_seconds"] = time.perf_counter() - start
    obj.slim.render_resolution = 0.06
    out["stale_after_change"] = not current(obj)
    out["keeper_after_change"] = yield from blender_side.wait_until(lambda: current(obj), limit=60)
    blender_side.write_json("progress.json", {**out, "step": "keeper 2"})
    with bpy.context.temp_override(window=window, area=area):
        out["f12"] = sorted(bpy.ops.render.render('INVOKE_DEFAULT'))
    yield 0.5
    blender_side.write_json("progress.json", {**out, "step": "f12 started"})
    yield from blender_side.wait_until(lambda: not bpy.app.is_job_running('RENDER'), limit=60)
    yield 0.5
    image = bpy.data.images["Render Result"]
    path = blender_side.out_path("render.png")
    image.save_render(path)
    out["render_path"] = path
    blender_side.write_json("result.json", out)


blender_side.run_gui_steps(steps)
