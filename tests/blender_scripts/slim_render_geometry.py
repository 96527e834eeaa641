"""SLIM objects in Blender's own renders (blender/render_geometry.py).

argv: MODE ('repo' or 'zip:PATH', see slim_integration.load_addon) SIZE
ENGINES (comma-separated: cycles, eevee, workbench; workbench always runs).
A scene with the sample sphere carrying a red material, a green cube half in
front of it, a camera and a sun. Renders F12-style (bpy.ops.render.render)
with Cycles, EEVEE and Workbench, the sphere alone, the cube alone and both;
the GPU preview (slim.render_preview) from the same camera; the sphere after
its SLIM data changed; a three-frame animation of the moving sphere; saves
the file (save_pre writes current geometry) for a run without the add-on
(slim_render_plain.py). Writes *.npy masks and colours and result.json for
tests/test_render_geometry.py.
"""

import os
import sys
import time

import bpy
import numpy as np

import blender_side
from slim_integration import call_operator, fresh_file, import_file, load_addon, sample

addon = load_addon(sys.argv[1])
SIZE = int(sys.argv[2])
WANTED = set(sys.argv[3].split(",")) | {"workbench"}
rg = __import__(f"{addon.package}.blender.render_geometry", fromlist=["update"])
db = addon.datablock
transforms = __import__(f"{addon.package}.gpu.transforms", fromlist=["model_in_world"])
image_mod = __import__(f"{addon.package}.core.formats.image", fromlist=["read_png"])
out = {"blender": bpy.app.version_string, "timings": {}}
RED, GREEN = (0.8, 0.02, 0.02, 1.0), (0.02, 0.8, 0.02, 1.0)
EEVEE = 'BLENDER_EEVEE_NEXT' if bpy.app.version[:2] in ((4, 2), (4, 3), (4, 4)) else 'BLENDER_EEVEE'

# Count the render mesher's calls: a frame range must reuse the geometry.
calls = []
_real_build = rg.build_mesh


def counting_build(model, resolution, progress=None):
    calls.append(resolution)
    return _real_build(model, resolution, progress)


rg.build_mesh = counting_build

fresh_file()
scene = bpy.context.scene


def material(name, colour):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = colour
    mat.diffuse_color = colour  # Workbench's and the viewport's colour
    return mat


sphere = import_file(sample("sphere.slim"))
sphere.name = "sphere"
sphere.slim.render_resolution = 0.03
sphere.data.materials.append(material("red", RED))
bpy.ops.mesh.primitive_cube_add(size=0.8, location=(0.5, -0.5, 0.0))
cube = bpy.context.active_object
cube.data.materials.append(material("green", GREEN))
cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
scene.collection.objects.link(cam)
cam.location = (0.0, -7.0, 0.0)
cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
cam.data.lens = 50.0
cam.data.sensor_fit = 'VERTICAL'
cam.data.sensor_height = 20.0  # the frame spans 20 / 50 * 7 = 2.8 units at the sphere
scene.camera = cam
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", 'SUN'))
scene.collection.objects.link(sun)
sun.rotation_euler = (0.9, 0.0, 0.3)
scene.world = bpy.data.worlds.new("world")
scene.world.color = (0.3, 0.3, 0.3)
render = scene.render
render.resolution_x = render.resolution_y = SIZE
render.resolution_percentage = 100
render.film_transparent = True
render.image_settings.file_format = 'PNG'
render.image_settings.color_mode = 'RGBA'
scene.cycles.samples = 4
scene.cycles.use_denoising = False
scene.cycles.filter_width = 0.01
scene.cycles.device = 'CPU'
scene.display.shading.color_type = 'MATERIAL'
scene.display.shading.light = 'FLAT'  # Workbench: the material colour itself
scene.eevee.taa_render_samples = 1
scene.eevee.use_shadows = False  # EEVEE's shadow maps cost minutes on a software GL; Cycles keeps its shadows
scene.view_settings.view_transform = 'Standard'  # AgX would desaturate the lit red


def f12(name, engine):
    """bpy.ops.render.render as F12 does it (render_pre included); the image, row 0 on top."""
    render.engine = engine
    render.filepath = blender_side.out_path(f"{name}.png")
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    out["timings"][name] = time.perf_counter() - start
    image = bpy.data.images.load(render.filepath)
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(SIZE, SIZE, 4)[::-1]
    bpy.data.images.remove(image)
    return pixels


def save(name, array):
    np.save(blender_side.out_path(f"{name}.npy"), array)


# The first F12 generates the geometry (render_pre, main thread in -b).
out["stale_before"] = [o.name for o in rg.stale_objects([sphere])]
engines = {"cycles": 'CYCLES', "eevee": EEVEE, "workbench": 'BLENDER_WORKBENCH'}
for label, engine in engines.items():
    if label not in WANTED:
        continue
    cube.hide_render = True
    save(f"{label}_sphere", f12(f"{label}_sphere", engine))
    cube.hide_render, sphere.hide_render = False, True
    save(f"{label}_cube", f12(f"{label}_cube", engine))
    sphere.hide_render = False
    save(f"{label}_both", f12(f"{label}_both", engine))
out["calls_after_engines"] = len(calls)
out["render_vertices"] = db.render_vertex_count(sphere.data)
out["render_faces"] = len(sphere.data.polygons)

# The GPU preview of the same camera (SLIM objects only; the cube is not drawn).
path = blender_side.out_path("preview.png")
result, message = call_operator(bpy.ops.slim.render_preview, filepath=path, transparent=True)
out["preview"] = [sorted(result), message]
save("preview", image_mod.read_png(path) / 255.0)  # uint8 -> the renders' 0..1
# The whole scene: the cube by Workbench, composited with the SLIM passes by depth.
path = blender_side.out_path("preview_whole.png")
calls_before = len(calls)
render.engine = 'CYCLES'  # the scene pass uses Workbench and must restore this
result, message = call_operator(bpy.ops.slim.render_preview, filepath=path, transparent=True, whole_scene=True)
out["preview_whole"] = [sorted(result), message, len(calls) - calls_before, render.engine]
save("preview_whole", image_mod.read_png(path) / 255.0)

# Change the SLIM data: the next render uses the new surface.
model = db.model_from_object(sphere)
matrix = np.diag([0.7, 0.7, 0.7, 1.0])
db.write_model_to_mesh(sphere.data, transforms.model_in_world(model, matrix, name="sphere"))
out["stale_after_edit"] = [o.name for o in rg.stale_objects([sphere])]
cube.hide_render = True
save("workbench_changed", f12("workbench_changed", 'BLENDER_WORKBENCH'))

# Three frames of a moving sphere; one generation for the range.
calls.clear()
render.engine = 'BLENDER_WORKBENCH'
scene.frame_start, scene.frame_end = 1, 3
sphere.location = (-0.5, 0.0, 0.0)
sphere.keyframe_insert("location", frame=1)
sphere.location = (0.5, 0.0, 0.0)
sphere.keyframe_insert("location", frame=3)
render.filepath = blender_side.out_path("anim_")
start = time.perf_counter()
bpy.ops.render.render(animation=True)
out["timings"]["animation"] = time.perf_counter() - start
out["animation_calls"] = len(calls)
frames = []
for frame in (1, 2, 3):
    image = bpy.data.images.load(render.frame_path(frame=frame))
    frames.append(np.array(image.pixels[:], dtype=np.float32).reshape(SIZE, SIZE, 4)[::-1])
save("animation", np.stack(frames))

# Save (save_pre) for the run without the add-on; the frame it must match.
scene.frame_set(2)
calls.clear()
db.write_model_to_mesh(sphere.data, db.model_from_object(sphere))  # stale again: save_pre regenerates
cube.hide_render = False
render.engine = 'BLENDER_WORKBENCH'
blend = blender_side.out_path("farm.blend")
start = time.perf_counter()
bpy.ops.wm.save_as_mainfile(filepath=blend)
out["timings"]["save"] = time.perf_counter() - start
out["save_calls"] = len(calls)
out["saved_faces"] = len(sphere.data.polygons)
out["blend_bytes"] = os.path.getsize(blend)
save("workbench_saved", f12("workbench_saved", 'BLENDER_WORKBENCH'))
out["save_render_calls"] = len(calls)
blender_side.write_json("result.json", out)
