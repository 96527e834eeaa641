"""The SLIM data block survives everything a .blend goes through.

argv: MODE ('repo' or 'zip:PATH', see slim_integration.load_addon).
Writes result.json: per check, the fields that differ from the file on disk
([] = bit for bit) and the other facts tests/test_blender_datablock.py asserts.
"""

import sys

import bpy
import bmesh  # importable once bpy is
import numpy as np

import blender_side
from slim_integration import fresh_file, import_file, load_addon, model_diff, sample

addon = load_addon(sys.argv[1])
db, io = addon.datablock, addon.io
out = {"blender": bpy.app.version_string, "package": addon.package}
SAMPLES = {"torus": "torus.slim", "torus_t": "torus.slim2t", "sphere": "sphere.slim"}
truth = {}
for name, filename in SAMPLES.items():
    truth[name] = io.load_model(sample(filename))


def diff(obj, name):
    return model_diff(db.model_from_object(obj), truth[name])


# --------------------------------------------------------------- import
fresh_file()
for name, filename in SAMPLES.items():
    obj = import_file(sample(filename))
    obj.name = name
out["imported"] = {name: diff(bpy.data.objects[name], name) for name in SAMPLES}
out["node_count"] = {name: bpy.data.objects[name].slim.node_count for name in SAMPLES}
out["display_type"] = bpy.data.objects["torus"].display_type
plain = bpy.data.objects.new("plain", bpy.data.meshes.new("plain"))
bpy.context.collection.objects.link(plain)
empty = bpy.data.objects.new("empty", None)
bpy.context.collection.objects.link(empty)
out["plain_node_count"] = [plain.slim.node_count, empty.slim.node_count]
try:
    plain.slim.node_count = 5
    out["node_count_writable"] = True
except (AttributeError, TypeError):
    out["node_count_writable"] = False

# Bounds: the two corner vertices make Blender's box the leaves' support box.
torus = bpy.data.objects["torus"]
lo, hi = truth["torus"].bounds(leaves_only=True)
box = np.array([tuple(c) for c in torus.bound_box])
out["bounds_error"] = float(max(np.abs(box.min(0) - lo).max(), np.abs(box.max(0) - hi).max()))

# Object transforms and parenting never touch the arrays.
parent = bpy.data.objects.new("parent", None)
bpy.context.collection.objects.link(parent)
parent.rotation_euler = (0.4, 0.2, 1.0)
torus.parent = parent
torus.location = (1.0, -2.0, 0.5)
torus.rotation_euler = (0.1, 0.7, -0.3)
torus.scale = (1.0, 2.5, 0.5)
bpy.context.view_layer.update()
out["transformed"] = diff(torus, "torus")

# Apply Transform moves the carrier's vertices; the add-on applies the same
# map to the arrays (exactly for a similarity, enclosed otherwise).
transforms = __import__(f"{addon.package}.gpu.transforms", fromlist=["model_in_world"])
poly = __import__(f"{addon.package}.core.model.polynomial", fromlist=["evaluate"])


def node_function_error(model, world, matrix, samples=16, seed=2):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(samples, 3))
    u *= (rng.random((samples, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = model.centers[:, None, :] + model.radii[:, None, None] * u[None]
    y = x @ matrix[:3, :3].T + matrix[:3, 3]
    u_world = (y - world.centers[:, None, :]) / world.radii[:, None, None]
    g = poly.evaluate(model.coeffs[:, None, :], u[None])
    return float(np.abs(poly.evaluate(world.coeffs[:, None, :], u_world) - g).max() / np.abs(model.coeffs).max())


applied = {}
for label, scale in (("similarity", (1.5, 1.5, 1.5)), ("non_uniform", (1.0, 2.0, 0.5))):
    obj = db.object_from_model(bpy.context, truth["sphere"], f"apply_{label}")
    obj.location = (0.5, -1.0, 2.0)
    obj.rotation_euler = (0.4, -0.2, 0.9)
    obj.scale = scale
    bpy.context.view_layer.update()
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    bpy.context.view_layer.update()  # the depsgraph handler bakes the map into the arrays
    baked = db.model_from_object(obj)
    sigma = np.linalg.svd(matrix[:3, :3], compute_uv=False)
    applied[label] = {
        "identity_matrix": bool(np.allclose(np.array(obj.matrix_world), np.eye(4))),
        "center_error": float(np.abs(baked.centers - (truth["sphere"].centers @ matrix[:3, :3].T + matrix[:3, 3])).max()),
        "function_error": node_function_error(truth["sphere"], baked, matrix),
        "radius_ratio": float(np.median(baked.radii / truth["sphere"].radii)),
        "sigma": sigma.tolist(),
        "in_step": db.sync_carrier(obj.data) == "",
    }
# Moving one vertex is not a transform: the arrays stay as they were.
obj = db.object_from_model(bpy.context, truth["sphere"], "edited")
obj.data.vertices[5].co = (9.0, 9.0, 9.0)
obj.data.update()
bpy.context.view_layer.update()
applied["single_vertex"] = {"arrays": model_diff(db.model_from_object(obj), truth["sphere"])}
try:
    db.sync_carrier(obj.data)
    applied["single_vertex"]["error"] = None
except addon.errors.SlimFormatError as exc:
    applied["single_vertex"]["error"] = str(exc)
out["apply_transform"] = applied

# --------------------------------------------------------- save, reload
blend = blender_side.out_path("scene.blend")
# Saving makes every SLIM object's render mesh current (save_pre); a coarse
# resolution keeps that cheap here (render meshes are tested in
# tests/test_render_geometry.py).
for each in bpy.data.objects:
    if db.is_slim_object(each):
        each.slim.render_resolution = 0.1
bpy.ops.wm.save_as_mainfile(filepath=blend)
fresh_file()
bpy.ops.wm.open_mainfile(filepath=blend)
out["reloaded"] = {name: diff(bpy.data.objects[name], name) for name in SAMPLES}
out["reloaded_node_count"] = bpy.data.objects["torus"].slim.node_count
out["reloaded_parent"] = bpy.data.objects["torus"].parent.name
out["reloaded_scale"] = list(bpy.data.objects["torus"].scale)

# ------------------------------------------------------------ undo, redo
fresh_file()
bpy.ops.ed.undo_push(message="empty")
import_file(sample("torus.slim")).name = "torus"
obj = bpy.data.objects["torus"]
obj.location = (3.0, 0.0, 0.0)
bpy.ops.ed.undo_push(message="move")
names = [sorted(o.name for o in bpy.data.objects)]
bpy.ops.ed.undo()  # back to the imported, unmoved object
names.append(sorted(o.name for o in bpy.data.objects))
out["undo_location"] = list(bpy.data.objects["torus"].location)
bpy.ops.ed.undo()  # before the import
names.append(sorted(o.name for o in bpy.data.objects))
out["undo_meshes_after_full_undo"] = len(bpy.data.meshes)
bpy.ops.ed.redo()
bpy.ops.ed.redo()
names.append(sorted(o.name for o in bpy.data.objects))
out["undo_names"] = names
out["redo"] = diff(bpy.data.objects["torus"], "torus")
out["redo_location"] = list(bpy.data.objects["torus"].location)

# ----------------------------------------------------------- duplicates
obj = bpy.data.objects["torus"]
for other in bpy.context.selected_objects:
    other.select_set(False)
obj.select_set(True)
bpy.context.view_layer.objects.active = obj
bpy.ops.object.duplicate(linked=True)
linked = bpy.context.view_layer.objects.active
obj.select_set(False)
linked.select_set(False)
obj.select_set(True)
bpy.context.view_layer.objects.active = obj
bpy.ops.object.duplicate(linked=False)
full = bpy.context.view_layer.objects.active
out["duplicate_linked_shares_mesh"] = linked.data == obj.data and linked != obj
out["duplicate_full_own_mesh"] = full.data != obj.data
out["duplicate_linked"] = diff(linked, "torus")
out["duplicate_full"] = diff(full, "torus")
out["duplicate_display"] = [linked.display_type, full.display_type]

# ---------------------------------------------------------- append, link
fresh_file()
with bpy.data.libraries.load(blend, link=False) as (src, dst):
    dst.objects = ["torus", "sphere"]
for o in dst.objects:
    bpy.context.collection.objects.link(o)
out["appended"] = {name: diff(bpy.data.objects[name], name) for name in ("torus", "sphere")}
out["appended_library"] = [bpy.data.objects[n].library is None for n in ("torus", "sphere")]
fresh_file()
with bpy.data.libraries.load(blend, link=True) as (src, dst):
    dst.objects = ["torus_t"]
for o in dst.objects:
    bpy.context.collection.objects.link(o)
linked_obj = dst.objects[0]
out["linked"] = diff(linked_obj, "torus_t")
out["linked_library"] = linked_obj.library is not None and linked_obj.data.library is not None
out["linked_node_count"] = linked_obj.slim.node_count

# -------------------------------------------------------- corrupt blocks
fresh_file()
errors = {}


def corrupt(label, damage):
    obj = db.object_from_model(bpy.context, truth["sphere"], label)
    damage(obj.data)
    try:
        db.model_from_object(obj)
        errors[label] = None
    except addon.errors.SlimFormatError as exc:
        errors[label] = str(exc)


def delete_vertex(mesh):
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[3]], context='VERTS')
    bm.to_mesh(mesh)
    bm.free()


def nan_radius(mesh):
    bits = np.empty(2 * len(mesh.vertices), dtype=np.int32)
    attr = mesh.attributes["slim_radius"]
    attr.data.foreach_get("value", bits)
    values = bits.view(np.float64)
    values[7] = np.nan
    attr.data.foreach_set("value", bits)


def bad_parent(mesh):
    values = np.empty(len(mesh.vertices), dtype=np.int32)
    mesh.attributes["slim_parent"].data.foreach_get("value", values)
    values[0] = 10 ** 6
    mesh.attributes["slim_parent"].data.foreach_set("value", values)


corrupt("deleted_vertex", delete_vertex)
corrupt("nan_radius", nan_radius)
corrupt("bad_parent", bad_parent)
corrupt("missing_attribute", lambda m: m.attributes.remove(m.attributes["slim_k05"]))
corrupt("bad_count", lambda m: m.__setitem__("slim_node_count", "many"))
corrupt("bad_metadata", lambda m: m.__setitem__("slim_metadata", "{not json"))
corrupt("bad_degree", lambda m: m.attributes["slim_degree"].data[2].__setattr__("value", 7))
out["corrupt"] = errors
try:
    db.model_from_object(bpy.data.objects.new("nothing", None))
    out["not_slim"] = None
except addon.errors.SlimFormatError as exc:
    out["not_slim"] = str(exc)

# The preferences are found under the extension's own module name.
if addon.package != "slim_addon":
    prefs = bpy.context.preferences.addons[addon.package[: -len(".slim_addon")]].preferences
    out["preferences"] = [prefs.default_tolerance, prefs.default_shading]

blender_side.write_json("result.json", out)
