"""Import and export operators: multiple files, failures that leave bpy.data
as it was, model- and world-coordinate export checked by evaluating every
node's function, atomic writes, drag and drop registration, menus.

argv: MODE ('repo' or 'zip:PATH'). Writes result.json for
tests/test_blender_io.py.
"""

import math
import os
import shutil
import sys

import bpy
import numpy as np

import blender_side
from slim_integration import (call_operator, data_counts, fresh_file, import_file, load_addon,
                              model_diff, sample)

addon = load_addon(sys.argv[1])
db, io, poly = addon.datablock, addon.io, addon.polynomial
out = {"blender": bpy.app.version_string}
work = blender_side.out_path("files")
os.makedirs(work, exist_ok=True)
truth = io.load_model(sample("torus.slim"))

# ------------------------------------------------------- multiple files
fresh_file()
bpy.ops.ed.undo_push(message="empty")
result = bpy.ops.import_scene.slim('EXEC_DEFAULT', True, directory=os.path.join(os.environ["SLIM_REPO"], "sample_models"),
                                   files=[{"name": "torus.slim"}, {"name": "sphere.slim"}, {"name": "planes.slim"}])
out["multi_result"] = sorted(result)
out["multi_objects"] = sorted(o.name for o in bpy.data.objects)
out["multi_selected"] = sorted(o.name for o in bpy.context.selected_objects)
out["multi_node_counts"] = sorted(o.slim.node_count for o in bpy.data.objects)
bpy.ops.ed.undo()
out["multi_after_one_undo"] = sorted(o.name for o in bpy.data.objects)

# ------------------------------------------------------ failed imports
truncated = os.path.join(work, "truncated.slim")
with open(sample("torus.slim"), "rb") as src:
    blob = src.read()
with open(truncated, "wb") as dst:
    dst.write(blob[: len(blob) // 2])
garbage = os.path.join(work, "garbage.slim2t")
with open(garbage, "wb") as dst:
    dst.write(os.urandom(999))
wrong_ext = os.path.join(work, "model.txt")
shutil.copy(sample("torus.slim"), wrong_ext)

fresh_file()
import_file(sample("sphere.slim"))  # something already in the scene
failures = {}
cases = {
    "missing": dict(filepath=os.path.join(work, "nope.slim")),
    "truncated": dict(filepath=truncated),
    "garbage": dict(filepath=garbage),
    "wrong_extension": dict(filepath=wrong_ext),
    "directory": dict(filepath=work),
    "good_and_bad": dict(directory=work + os.sep, files=[{"name": "truncated.slim"}]),
    "mixed": dict(directory=os.path.dirname(sample("torus.slim")) + os.sep,
                  files=[{"name": "torus.slim"}, {"name": "missing.slim"}]),
}
for label, kwargs in cases.items():
    before = data_counts()
    names_before = sorted(o.name for o in bpy.data.objects)
    result, message = call_operator(bpy.ops.import_scene.slim, 'EXEC_DEFAULT', True, **kwargs)
    failures[label] = {
        "result": result,
        "message": message,
        "counts_unchanged": data_counts() == before,
        "names_unchanged": sorted(o.name for o in bpy.data.objects) == names_before,
    }
out["failures"] = failures

def operator_output(op, **kwargs):
    """call_operator, plus what Blender printed meanwhile (its INFO and
    WARNING reports go to stdout in background mode)."""
    import ctypes
    import tempfile

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    libc.fflush(None)
    saved = os.dup(1)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 1)
        try:
            result = call_operator(op, **kwargs)
        finally:
            sys.stdout.flush()
            libc.fflush(None)
            os.dup2(saved, 1)
            os.close(saved)
        captured.seek(0)
        return result, captured.read().decode(errors="replace")


# -------------------------------------------------- export, model space
fresh_file()
obj = import_file(sample("torus.slim"))
obj.location = (5.0, 1.0, 2.0)
obj.rotation_euler = (0.3, 0.2, 0.1)
bpy.context.view_layer.update()
model_path = os.path.join(work, "model.slim")
out["export_model_result"], _ = call_operator(bpy.ops.export_scene.slim, filepath=model_path)
out["export_model"] = model_diff(io.load_model(model_path), truth)

t_obj = import_file(sample("torus.slim2t"))
truth_t = io.load_model(sample("torus.slim2t"))
path_t = os.path.join(work, "again.slim2t")
out["export_slim2t_result"], _ = call_operator(bpy.ops.export_scene.slim, filepath=path_t, file_format='SLIM2T')
again = io.load_model(path_t)
out["export_slim2t_same_centers"] = bool(np.array_equal(again.centers, truth_t.centers))
out["export_slim2t_coeff_rel"] = float(np.abs(again.coeffs - truth_t.coeffs).max() / np.abs(truth_t.coeffs).max())
# The format option picks the extension.
out["export_ext_result"], _ = call_operator(bpy.ops.export_scene.slim, filepath=os.path.join(work, "noext"),
                                             file_format='SLIM2T')
out["export_ext_written"] = os.path.exists(os.path.join(work, "noext.slim2t"))


# ------------------------------------------------- export, world space
def node_function_error(model, world, matrix, samples=24, seed=1):
    """max over nodes and sample points u in each support of
    |g'(u') - g(u)| / max|coeffs|, u' the image of x = c + r u."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(samples, 3))
    u *= (rng.random((samples, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = model.centers[:, None, :] + model.radii[:, None, None] * u[None]
    y = x @ matrix[:3, :3].T + matrix[:3, 3]
    u_world = (y - world.centers[:, None, :]) / world.radii[:, None, None]
    g = poly.evaluate(model.coeffs[:, None, :], u[None])
    g_world = poly.evaluate(world.coeffs[:, None, :], u_world)
    return float(np.abs(g_world - g).max() / np.abs(model.coeffs).max())


def export_world(obj, name, **kwargs):
    path = os.path.join(work, name)
    result, message = call_operator(bpy.ops.export_scene.slim, filepath=path, use_world_coordinates=True, **kwargs)
    if result != ["FINISHED"]:
        return {"result": result, "message": message, "written": os.path.exists(path)}
    world = io.load_model(path)
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    sigma = np.linalg.svd(matrix[:3, :3], compute_uv=False)
    return {
        "result": result,
        "function_error": node_function_error(truth, world, matrix),
        "center_error": float(np.abs(world.centers - (truth.centers @ matrix[:3, :3].T + matrix[:3, 3])).max()),
        "radius_ratio": [float((world.radii / truth.radii).min()), float((world.radii / truth.radii).max())],
        "sigma": sigma.tolist(),
        "degrees_same": bool(np.array_equal(world.degrees, truth.degrees)),
        "parents_same": bool(np.array_equal(world.parents, truth.parents)),
    }


fresh_file()
obj = import_file(sample("torus.slim"))
parent = bpy.data.objects.new("parent", None)
bpy.context.collection.objects.link(parent)
parent.location = (0.5, -1.0, 2.0)
parent.rotation_euler = (0.0, 0.0, math.radians(30))
parent.scale = (1.5, 1.5, 1.5)
obj.parent = parent
obj.location = (1.0, 2.0, 3.0)
obj.rotation_euler = (0.3, -0.5, 1.1)
obj.scale = (2.0, 2.0, 2.0)
bpy.context.view_layer.update()
bpy.context.view_layer.objects.active = obj
world = {"similarity": export_world(obj, "similarity.slim")}
obj.scale = (-2.0, 2.0, 2.0)  # a mirror is a similarity too
bpy.context.view_layer.update()
world["mirror"] = export_world(obj, "mirror.slim")
obj.scale = (1.0, 3.0, 0.5)
bpy.context.view_layer.update()
world["non_uniform_refused"] = export_world(obj, "refused.slim")
world["non_uniform_enclose"] = export_world(obj, "enclose.slim", non_uniform_scale='ENCLOSE')
obj.scale = (1.0, 0.0, 1.0)
bpy.context.view_layer.update()
world["zero_scale"] = export_world(obj, "zero.slim", non_uniform_scale='ENCLOSE')
parent.scale = obj.scale = (1.0, 1.0, 1.0)
parent.rotation_euler = obj.rotation_euler = (0.0, 0.0, 0.0)
parent.location = (0.0, 0.0, 0.0)
obj.location = (0.25, 0.5, 4.0)
bpy.context.view_layer.update()
world["translation"] = export_world(obj, "translation.slim")
out["world"] = world

# A .slim2t far from the origin: written, with a warning about its float32 centres.
obj.location = (1e5, 0.0, 0.0)
bpy.context.view_layer.update()
far_path = os.path.join(work, "far.slim2t")
(out["far_slim2t_result"], _), out["far_slim2t_output"] = operator_output(
    bpy.ops.export_scene.slim, filepath=far_path, use_world_coordinates=True, file_format='SLIM2T')
out["far_slim2t_written"] = os.path.exists(far_path)

# ------------------------------------------------------- atomic writes
fresh_file()
good = import_file(sample("sphere.slim"))
target = os.path.join(work, "keep.slim")
call_operator(bpy.ops.export_scene.slim, filepath=target)
with open(target, "rb") as fh:
    before = fh.read()
broken = db.object_from_model(bpy.context, truth, "broken")
broken.data.attributes.remove(broken.data.attributes["slim_radius"])
bpy.context.view_layer.objects.active = broken
result, message = call_operator(bpy.ops.export_scene.slim, filepath=target)
with open(target, "rb") as fh:
    after = fh.read()
out["export_corrupt"] = {"result": result, "message": message, "file_unchanged": before == after}
bpy.context.view_layer.objects.active = good
result, message = call_operator(bpy.ops.export_scene.slim, filepath=os.path.join(work, "no", "such", "dir.slim"))
out["export_bad_folder"] = {"result": result, "message": message}
out["temp_files_left"] = sorted(n for n in os.listdir(work) if n.startswith("."))
plain = bpy.data.objects.new("plain", bpy.data.meshes.new("plain"))
bpy.context.collection.objects.link(plain)
bpy.context.view_layer.objects.active = plain
out["export_poll_plain"] = bpy.ops.export_scene.slim.poll()

# --------------------------------------------- drag and drop, menus
handler = getattr(bpy.types, "SLIM_FH_import", None)
out["file_handler"] = None if handler is None else {
    "operator": handler.bl_import_operator,
    "extensions": handler.bl_file_extensions,
    "is_file_handler": issubclass(handler, bpy.types.FileHandler),
    "poll_drop_without_3d_view": bool(handler.poll_drop(bpy.context)),
}
import_menu = bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
export_menu = bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
object_menu = bpy.types.VIEW3D_MT_object._dyn_ui_initialize()
ops_io = addon.operators_io
out["menus"] = [ops_io.menu_import in import_menu, ops_io.menu_export in export_menu,
                any(getattr(f, "__name__", "") == "menu_object" for f in object_menu)]

blender_side.write_json("result.json", out)
