"""A million-node SLIM object in Blender (bpy 5.0.1): bench/section_million.py
runs it. argv: MODEL.slim. Imports the model (the import operator), saves the
file (save_pre makes the render geometry first), saves it again (render rows
current), opens it again and reads the model back. Writes result.json with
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
