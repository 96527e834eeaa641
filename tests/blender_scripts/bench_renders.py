"""Time to the first render and to later frames of a SLIM object in `blender -b`
style (bpy 5.0.1): bench/section_renders.py runs it per model.

argv: MODEL.slim SIZE FRAMES ENGINE RESOLUTION (0: automatic). Imports the
model, adds a camera framing it and a sun, renders frames 1..FRAMES
(bpy.ops.render.render, so render_pre generates the render geometry before
frame 1 and reuses it after), then saves the file compressed and not, with
and without the render rows. Writes result.json.
"""

import os
import sys
import time

import bpy
import numpy as np

import blender_side
from slim_integration import fresh_file, import_file, load_addon

addon = load_addon("repo")
db = addon.datablock
path, size, frames, engine, resolution = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], float(sys.argv[5])

fresh_file()
start = time.perf_counter()
obj = import_file(path)
imported = time.perf_counter() - start
obj.slim.render_resolution = resolution
model = db.model_from_object(obj)
lo, hi = model.bounds(leaves_only=True)
centre, extent = (lo + hi) / 2, float(np.max(hi - lo))
scene = bpy.context.scene
cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
scene.collection.objects.link(cam)
cam.location = (centre[0], centre[1] - 3.0 * extent, centre[2])
cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
scene.camera = cam
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", 'SUN'))
scene.collection.objects.link(sun)
sun.rotation_euler = (0.9, 0.0, 0.3)
scene.render.engine = engine
scene.render.resolution_x = scene.render.resolution_y = size
scene.render.resolution_percentage = 100
scene.cycles.samples = 4
scene.cycles.device = 'CPU'
obj.rotation_mode = 'XYZ'
obj.keyframe_insert("rotation_euler", frame=1)
obj.rotation_euler = (0.0, 0.0, 0.5)
obj.keyframe_insert("rotation_euler", frame=max(frames, 2))

times = []
for frame in range(1, frames + 1):
    scene.frame_set(frame)
    scene.render.filepath = blender_side.out_path(f"frame_{frame}.png")
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    times.append(time.perf_counter() - start)

mesh = obj.data
sizes = {}
for compress in (False, True):
    target = blender_side.out_path(f"with_{int(compress)}.blend")
    bpy.ops.wm.save_as_mainfile(filepath=target, compress=compress, copy=True)
    sizes[f"with_render_rows_compressed_{compress}"] = os.path.getsize(target)
    os.remove(target)
vertices, faces = db.render_vertex_count(mesh), len(mesh.polygons)
info = {"error": float(mesh.get(db.PROP_RENDER_ERROR, 0.0)), "seconds": float(mesh.get(db.PROP_RENDER_SECONDS, 0.0))}
bpy.app.handlers.save_pre.clear()  # keep the bare carrier for the baseline
db.clear_render_geometry(mesh)
for compress in (False, True):
    target = blender_side.out_path(f"without_{int(compress)}.blend")
    bpy.ops.wm.save_as_mainfile(filepath=target, compress=compress, copy=True)
    sizes[f"without_compressed_{compress}"] = os.path.getsize(target)
    os.remove(target)

blender_side.write_json("result.json", {
    "blender": bpy.app.version_string, "engine": engine, "size": size,
    "nodes": model.node_count, "leaves": int(np.count_nonzero(model.is_leaf)),
    "import_seconds": imported, "frame_seconds": times, "vertices": vertices, "faces": faces,
    "generation_seconds": info["seconds"], "expected_error": info["error"], "diagonal": float(np.linalg.norm(hi - lo)),
    "file_bytes": sizes,
})
