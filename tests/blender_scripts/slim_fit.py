"""Object > Fit SLIM Surface in background mode: a transformed torus mesh
becomes a SLIM object on top of it, in one undo step; the worker-thread job
reports progress and cancels; bad input is reported, not raised.

argv: MODE ('repo' or 'zip:PATH'). Writes result.json for
tests/test_blender_fit.py.
"""

import os
import sys
import time

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

import blender_side
from slim_integration import call_operator, data_counts, fresh_file, load_addon, run_cancelled_after

addon = load_addon(sys.argv[1])
fit_ops = __import__(f"{addon.package}.blender.operators_fit", fromlist=["FitJob"])
errors = addon.errors
camera_mod = __import__(f"{addon.package}.core.render.camera", fromlist=["Camera"])
raycast = __import__(f"{addon.package}.core.render.raycast", fromlist=["render"])
out = {"blender": bpy.app.version_string}

fresh_file()
bpy.ops.mesh.primitive_torus_add(major_radius=1.0, minor_radius=0.4, major_segments=64, minor_segments=32,
                                 location=(1.0, 2.0, 3.0))
source = bpy.context.active_object
source.rotation_euler = (0.3, 0.2, 0.1)
source.scale = (2.0, 2.0, 2.0)
bpy.context.view_layer.update()
bpy.ops.ed.undo_push(message="source")
before = data_counts()
start = time.perf_counter()
result, message = call_operator(bpy.ops.object.slim_fit, 'EXEC_DEFAULT', True, tolerance=0.002, max_degree='2')
seconds = time.perf_counter() - start
fitted = bpy.context.view_layer.objects.active
model = addon.datablock.model_from_object(fitted)
out["fit"] = {
    "result": result, "message": message, "seconds": seconds,
    "name": fitted.name, "node_count": fitted.slim.node_count, "max_degree": int(model.degrees.max()),
    "display_type": fitted.display_type,
    "same_matrix": bool(np.allclose(np.array(fitted.matrix_world), np.array(source.matrix_world))),
    "source_hidden": source.hide_get(),
    "new_objects": len(bpy.data.objects) - before["objects"],
}
# The fitted surface is the mesh's: per-pixel depth against a ray cast of
# the source triangles (both in the object's own space).
mesh = source.data
tree = BVHTree.FromPolygons([v.co for v in mesh.vertices], [p.vertices for p in mesh.polygons])
cam = camera_mod.Camera.framing((0, 0, 0), 1.45, width=64, height=64, direction=(0.2, -0.6, 1.0))
buffers = raycast.render(model, cam)
_, _, fwd = cam.basis()
origins, dirs = cam.pixel_rays()
truth = np.full((64, 64), np.inf)
for i, j in np.ndindex(64, 64):
    hit, _, _, dist = tree.ray_cast(Vector(origins[i, j]), Vector(dirs[i, j]))
    if hit is not None:
        truth[i, j] = dist * float(np.dot(dirs[i, j], fwd))
both = buffers["mask"] & np.isfinite(truth)
out["fit"]["mask_iou"] = float(both.sum() / max((buffers["mask"] | np.isfinite(truth)).sum(), 1))
out["fit"]["depth_error_p99"] = float(np.quantile(np.abs(buffers["depth"][both] - truth[both]), 0.99))
out["fit"]["diagonal"] = float(np.linalg.norm(np.ptp(np.array([v.co for v in mesh.vertices]), axis=0)))

source_name = source.name
bpy.ops.ed.undo()  # Python references die with undo: look the source up again
out["undo"] = {"objects": sorted(o.name for o in bpy.data.objects),
               "source_hidden": bpy.data.objects[source_name].hide_get()}

# The worker-thread job: progress comes in, and a cancel stops it.
points = np.random.default_rng(0).normal(size=(4000, 3))
points /= np.linalg.norm(points, axis=1, keepdims=True)
job = fit_ops.FitJob(points, points.copy(), None, {"tolerance": 0.002, "relative": True, "max_degree": 2})
seen = run_cancelled_after(job)
out["cancel"] = {"done": job.done, "error": type(job.error).__name__, "model": job.model is None,
                 "progress_calls": len(seen), "fractions_in_range": all(0.0 <= f <= 1.0 for f in seen)}
job = fit_ops.FitJob(points, points.copy(), None, {"tolerance": 0.01, "relative": True, "max_degree": 1})
job.thread.start()
job.thread.join(timeout=120)
out["thread_fit"] = {"done": job.done, "error": repr(job.error), "nodes": job.model.node_count if job.model else 0,
                     "final_fraction": job.fraction}

# Bad input: reported with the reason, nothing created.
fresh_file()
empty = bpy.data.objects.new("empty_mesh", bpy.data.meshes.new("empty_mesh"))
bpy.context.collection.objects.link(empty)
bpy.context.view_layer.objects.active = empty
before = data_counts()
out["empty"] = dict(zip(("result", "message"), call_operator(bpy.ops.object.slim_fit)))
out["empty"]["unchanged"] = data_counts() == before
few = bpy.data.meshes.new("two_points")
few.vertices.add(2)
few.vertices.foreach_set("co", [0, 0, 0, 1, 1, 1])
two = bpy.data.objects.new("two_points", few)
bpy.context.collection.objects.link(two)
bpy.context.view_layer.objects.active = two
before = data_counts()
out["two_points"] = dict(zip(("result", "message"), call_operator(bpy.ops.object.slim_fit)))
out["two_points"]["unchanged"] = data_counts() == before
slim = addon.datablock.object_from_model(bpy.context, addon.io.load_model(
    os.path.join(os.environ["SLIM_REPO"], "sample_models", "sphere.slim")), "slim")
out["poll_on_slim"] = bpy.ops.object.slim_fit.poll()

blender_side.write_json("result.json", out)
