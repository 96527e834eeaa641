"""Object > SLIM > Convert to Mesh in background mode: a transformed SLIM
torus becomes a mesh object beside it, in one undo step; the worker-thread
job reports progress and cancels; a corrupt block is reported with
nothing created.

argv: MODE ('repo' or 'zip:PATH'). Writes result.json and mesh.npz (the
mesh in object space, its corner normals) for tests/test_blender_to_mesh.py.
"""

import os
import sys

import bpy
import numpy as np

import blender_side
from slim_integration import (call_operator, data_counts, fresh_file, import_file, load_addon,
                              run_cancelled_after, sample)

addon = load_addon(sys.argv[1])
mesh_ops = __import__(f"{addon.package}.blender.operators_mesh", fromlist=["MeshJob"])
RESOLUTION = 0.01
out = {"blender": bpy.app.version_string}

fresh_file()
slim = import_file(sample("torus.slim"))
slim.location = (1.0, -2.0, 0.5)
slim.rotation_euler = (0.4, 0.1, -0.3)
slim.scale = (1.5, 1.5, 1.5)
bpy.context.view_layer.update()
bpy.ops.ed.undo_push(message="transform")
slim_name = slim.name
before = data_counts()
result, message = call_operator(bpy.ops.object.slim_to_mesh, 'EXEC_DEFAULT', True, resolution=RESOLUTION)
made = bpy.context.view_layer.objects.active
mesh = made.data

n_vertices, n_loops = len(mesh.vertices), len(mesh.loops)
co = np.empty(3 * n_vertices, dtype=np.float32)
mesh.vertices.foreach_get("co", co)
loop_vertex = np.empty(n_loops, dtype=np.int32)
mesh.loops.foreach_get("vertex_index", loop_vertex)
loop_edge = np.empty(n_loops, dtype=np.int32)
mesh.loops.foreach_get("edge_index", loop_edge)
corner_normals = np.empty(3 * n_loops, dtype=np.float32)
mesh.corner_normals.foreach_get("vector", corner_normals)
smooth = np.empty(len(mesh.polygons), dtype=bool)
mesh.polygons.foreach_get("use_smooth", smooth)
faces_per_edge = np.bincount(loop_edge, minlength=len(mesh.edges))
np.savez(blender_side.out_path("mesh.npz"), vertices=co.reshape(-1, 3), loop_vertex=loop_vertex,
         corner_normals=corner_normals.reshape(-1, 3))
source = bpy.data.objects.get(slim_name)
out["convert"] = {
    "result": result, "message": message, "name": made.name, "type": made.type,
    "new_objects": len(bpy.data.objects) - before["objects"],
    "vertices": n_vertices, "faces": len(mesh.polygons), "edges": len(mesh.edges),
    "triangles_only": bool(np.all(np.array([p.loop_total for p in mesh.polygons]) == 3)),
    "edges_in_two_faces": bool(len(mesh.edges) > 0 and np.all(faces_per_edge == 2)),
    "all_smooth": bool(smooth.all()),
    "has_custom_normals": bool(mesh.has_custom_normals),
    "same_matrix": bool(np.allclose(np.array(made.matrix_world), np.array(source.matrix_world))),
    "slim_kept": source is not None and addon.datablock.is_slim_object(source) and source.slim.node_count == 1017,
    "active_is_mesh": bpy.context.view_layer.objects.active == made and made.select_get(),
    "source_selected": source.select_get(),
}

bpy.ops.ed.undo()  # Python references die with undo: look objects up by name
out["undo"] = {"objects": sorted(o.name for o in bpy.data.objects), "counts_restored": data_counts() == before}

# A finer, adaptive conversion in model units is accepted too.
bpy.context.view_layer.objects.active = bpy.data.objects[slim_name]
result, message = call_operator(bpy.ops.object.slim_to_mesh, 'EXEC_DEFAULT', True,
                                resolution=0.06, relative=False, adaptive=True)
out["adaptive"] = {"result": result, "faces": len(bpy.context.view_layer.objects.active.data.polygons)}

# The worker-thread job: progress comes in, and a cancel stops it.
model = addon.datablock.model_from_object(bpy.data.objects[slim_name])
job = mesh_ops.MeshJob(model, {"resolution": RESOLUTION, "relative": True})
seen = run_cancelled_after(job)
out["cancel"] = {"done": job.done, "error": type(job.error).__name__, "no_mesh": job.mesh is None,
                 "progress_calls": len(seen), "fractions_in_range": all(0.0 <= f <= 1.0 for f in seen)}
job = mesh_ops.MeshJob(model, {"resolution": 0.05, "relative": True})
job.thread.start()
job.thread.join(timeout=120)
out["thread_job"] = {"done": job.done, "error": repr(job.error), "faces": len(job.mesh.faces) if job.mesh else 0,
                     "final_fraction": job.fraction}

# A corrupt block (a coefficient attribute deleted by a script): reported,
# nothing created.
fresh_file()
broken = import_file(sample("sphere.slim"))
broken.data.attributes.remove(broken.data.attributes["slim_k05"])
before = data_counts()
out["corrupt"] = dict(zip(("result", "message"), call_operator(bpy.ops.object.slim_to_mesh)))
out["corrupt"]["unchanged"] = data_counts() == before
plain = bpy.data.objects.new("plain", bpy.data.meshes.new("plain"))
bpy.context.collection.objects.link(plain)
bpy.context.view_layer.objects.active = plain
out["poll_on_plain_mesh"] = bpy.ops.object.slim_to_mesh.poll()

blender_side.write_json("result.json", out)
