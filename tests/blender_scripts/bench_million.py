"""A million-node SLIM object in Blender (bpy 5.0.1): bench/section_million.py
runs it. argv: MODEL.slim. Imports the model (the import operator), draws
its first frame the way the 3D view's draw handler does (viewport.draw_objects
into a 512x512 offscreen target: the model read from the object, the LOD
cut's one-off layout and shading figures, the GPU upload, the passes and the
composite), saves the file (save_pre makes the render geometry first), saves
it again (render rows current), opens it again and reads the model back. Writes result.json with
seconds, file sizes and the process's peak resident memory after each step.
"""

import os
import resource
import sys
import time

import bpy
import numpy as np

import blender_side
from slim_integration import fresh_file, import_file, load_addon

addon = load_addon("repo")
db = addon.datablock
path = sys.argv[1]


def peak_mb() -> float:
    """This process's resident high-water mark (VmHWM). Not ru_maxrss:
    Linux keeps that across exec, so it would start at the forking parent's
    size (the bench process, with the model loaded)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


steps = {}


def timed(name, function):
    start = time.perf_counter()
    out = function()
    steps[name] = {"seconds": time.perf_counter() - start, "peak_mb": peak_mb()}
    return out


fresh_file()
steps["start"] = {"seconds": 0.0, "peak_mb": peak_mb()}
obj = timed("import", lambda: import_file(path))
name = obj.name


def first_frame(size: int = 512):
    import importlib

    import gpu

    Camera = importlib.import_module(addon.package + ".core.render.camera").Camera
    addon.gpu_context.ensure_gpu_context()
    lo, hi = (np.array(v, dtype=np.float64) for v in zip(*[(min(c), max(c)) for c in zip(*obj.bound_box)]))
    cam = Camera.framing(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)), size, size)
    color = gpu.types.GPUTexture((size, size), format='RGBA32F')
    depth = gpu.types.GPUTexture((size, size), format='DEPTH_COMPONENT32F')
    fb = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    with fb.bind():
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        gpu.state.viewport_set(0, 0, size, size)
        stats = addon.viewport.draw_objects([obj], cam.view_matrix(), cam.projection_matrix(), size, size)
        pixels = fb.read_color(0, 0, size, size, 4, 0, 'FLOAT')  # waits for the GPU
    pixels.dimensions = size * size * 4
    covered = int((np.array(pixels, dtype=np.float32).reshape(size, size, 4)[..., 3] > 0).sum())
    return {"drawn_nodes": int(stats[0].drawn_nodes), "covered_pixels": covered}


frame = timed("first LOD frame in the 3D view's path", first_frame)
steps["first LOD frame in the 3D view's path"].update(frame)
nodes = db.stored_node_count(obj)
target = blender_side.out_path("million.blend")
timed("first save (render geometry made)", lambda: bpy.ops.wm.save_as_mainfile(filepath=target))
steps["first save (render geometry made)"]["bytes"] = os.path.getsize(target)
mesh = obj.data
render = {"vertices": db.render_vertex_count(mesh), "faces": len(mesh.polygons),
          "generation_seconds": float(mesh.get(db.PROP_RENDER_SECONDS, 0.0))}
timed("second save", lambda: bpy.ops.wm.save_as_mainfile(filepath=target))
steps["second save"]["bytes"] = os.path.getsize(target)
timed("open", lambda: bpy.ops.wm.open_mainfile(filepath=target))
model = timed("read the model back", lambda: db.model_from_object(bpy.data.objects[name]))
source = addon.io.load_model(path)
same = bool(np.array_equal(model.coeffs, source.coeffs) and np.array_equal(model.centers, source.centers)
            and np.array_equal(model.parents, source.parents))
blender_side.write_json("result.json", {"blender": bpy.app.version_string, "nodes": nodes, "steps": steps,
                                        "render": render, "round_trip_exact": same})
