"""The viewport drawing code (draw handlers never fire in background mode, so
it is called with our own matrices into our own framebuffer): depth
compositing against a pre-filled depth buffer, both projections; order
independence of several objects; transforms against the CPU reference;
visibility; caches; corrupt blocks; and `slim.render_preview`.

argv: MODE ('repo' or 'zip:PATH'). Writes result.json (and a few PNGs) for
tests/test_blender_viewport.py.
"""

import math
import os
import sys

import bpy
import numpy as np
from mathutils import Matrix, Vector

import blender_side
from slim_integration import call_operator, fresh_file, import_file, load_addon, sample

addon = load_addon(sys.argv[1])
vp, db, io = addon.viewport, addon.datablock, addon.io
camera_mod = __import__(f"{addon.package}.core.render.camera", fromlist=["Camera"])
raycast = __import__(f"{addon.package}.core.render.raycast", fromlist=["render"])
image_mod = __import__(f"{addon.package}.core.formats.image", fromlist=["read_png"])
transforms = __import__(f"{addon.package}.gpu.transforms", fromlist=["model_in_world"])
Camera = camera_mod.Camera
out = {"blender": bpy.app.version_string}
W = H = 96
RED = (1.0, 0.0, 0.0, 1.0)

fresh_file()
addon.gpu_context.ensure_gpu_context()
import gpu
from gpu_extras.batch import batch_for_shader


_keep = []


def make_target(width=W, height=H):
    color = gpu.types.GPUTexture((width, height), format='RGBA32F')
    depth = gpu.types.GPUTexture((width, height), format='DEPTH_COMPONENT32F')
    _keep[:] = [color, depth]  # a framebuffer does not keep its textures alive
    return gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)


def read_target(fb, width=W, height=H):
    """(colour (H, W, 4), depth (H, W)), row 0 at the top."""
    c = fb.read_color(0, 0, width, height, 4, 0, 'FLOAT')
    c.dimensions = width * height * 4
    d = fb.read_depth(0, 0, width, height)
    d.dimensions = width * height
    return (np.array(c, dtype=np.float32).reshape(height, width, 4)[::-1],
            np.array(d, dtype=np.float32).reshape(height, width)[::-1])


def draw_plane(corners, view, proj, color=RED):
    """A world-space quad drawn with depth, as any scene object would be."""
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    quad = [corners[i] for i in (0, 1, 2, 0, 2, 3)]
    batch = batch_for_shader(shader, 'TRIS', {"pos": quad})
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_matrix(Matrix(view.tolist()))
        gpu.matrix.load_projection_matrix(Matrix(proj.tolist()))
        gpu.state.depth_test_set('LESS_EQUAL')
        gpu.state.depth_mask_set(True)
        shader.bind()
        shader.uniform_float("color", color)
        batch.draw(shader)
        gpu.state.depth_test_set('NONE')
        gpu.state.depth_mask_set(False)


def window_depth(view_depth, proj):
    """Depth-buffer value of points at a view depth (distance along -z);
    1 (the far plane) for misses (+inf)."""
    view_depth = np.asarray(view_depth, dtype=np.float64)
    z = -np.where(np.isfinite(view_depth), view_depth, 1.0)
    clip_z = proj[2, 2] * z + proj[2, 3]
    clip_w = proj[3, 2] * z + proj[3, 3]
    return np.where(np.isfinite(view_depth), 0.5 * clip_z / clip_w + 0.5, 1.0)


def draw_frame(view, proj, objects=None, plane=None, view_layer=None):
    fb = make_target()
    with fb.bind():
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        gpu.state.viewport_set(0, 0, W, H)
        if plane is not None:
            draw_plane(plane, view, proj)
        before = read_target(fb)
        if objects is None:
            stats = vp.draw_view(view_layer or bpy.context.view_layer, None, view, proj, W, H)
        else:
            stats = vp.draw_objects(objects, view, proj, W, H)
        after = read_target(fb)
    return before, after, stats


# --------------------------------------------------------- no SLIM objects
vp.CACHE.free()
bpy.ops.mesh.primitive_cube_add()
cam = Camera.framing((0, 0, 0), 2.0, width=W, height=H)
view, proj = cam.view_matrix(), cam.projection_matrix()
_, (empty_color, _), stats = draw_frame(view, proj)
out["no_slim"] = {"stats": len(stats), "renderer_created": vp.CACHE.has_renderer,
                  "drawn_pixels": int((empty_color[..., 3] > 0).sum()), "refs": vp.CACHE.slim_refs}

# ------------------------------------------------------- depth compositing
fresh_file()
torus = import_file(sample("torus.slim"))
plane = [(-3.0, -3.0, -1.2), (3.0, -3.0, 1.2), (3.0, 3.0, 1.2), (-3.0, 3.0, -1.2)]  # tilted, through the torus
composite = {}
for projection in ("perspective", "orthographic"):
    cam = Camera.framing((0, 0, 0), 1.9, width=W, height=H, projection=projection, direction=(0.3, -0.5, 1.0))
    view, proj = cam.view_matrix(), cam.projection_matrix()
    (plane_color, plane_depth), (color, depth), stats = draw_frame(view, proj, [torus], plane)
    buffers = vp.CACHE.renderer().read_buffers()
    mask = buffers["mask"]
    slim_depth = window_depth(buffers["depth"], proj)
    on_plane = plane_depth < 1.0
    eps = 2e-6
    slim_front = mask & (slim_depth < plane_depth - eps)
    plane_front = on_plane & (~mask | (plane_depth < slim_depth - eps))
    expected_depth = np.minimum(plane_depth, slim_depth)
    decided = slim_front | plane_front
    composite[projection] = {
        "drawn_nodes": stats[0].drawn_nodes,
        "slim_front_fraction": float(slim_front.mean()),
        "plane_front_of_slim_fraction": float((plane_front & mask).mean()),
        "slim_front_color_error": float(np.abs(color[slim_front] - buffers["color"][slim_front]).max()),
        "plane_front_is_red": bool(np.all(np.abs(color[plane_front] - RED) < 1e-6)),
        "depth_error": float(np.abs(depth[decided] - expected_depth[decided]).max()),
        "untouched_outside": bool(np.all(color[~mask & ~on_plane] == 0.0) and np.all(depth[~mask & ~on_plane] == 1.0)),
    }
    shot = np.concatenate([color, plane_color], axis=1)
    image_mod.write_png(blender_side.out_path(f"composite_{projection}.png"), shot)
out["composite"] = composite

# --------------------------------------------- several objects, any order
sphere = import_file(sample("sphere.slim"))
sphere.location = (0.9, 0.0, 0.4)
sphere.scale = (0.6, 0.6, 0.6)
sphere.slim.color = (0.2, 0.6, 0.9)
bpy.context.view_layer.update()
cam = Camera.framing((0, 0, 0), 2.0, width=W, height=H)
view, proj = cam.view_matrix(), cam.projection_matrix()
_, (ab, ab_depth), _ = draw_frame(view, proj, [torus, sphere])
_, (ba, ba_depth), _ = draw_frame(view, proj, [sphere, torus])
_, (only_torus, _), _ = draw_frame(view, proj, [torus])
_, (only_sphere, _), _ = draw_frame(view, proj, [sphere])
covered = ab[..., 3] > 0
out["order"] = {
    "max_difference": float(np.abs(ab - ba).max()),
    "depth_difference": float(np.abs(ab_depth - ba_depth).max()),
    "torus_pixels_shown": int((covered & np.all(ab == only_torus, axis=-1)).sum()),
    "sphere_pixels_shown": int((covered & np.all(ab == only_sphere, axis=-1)).sum()),
    "union_is_covered": bool(np.array_equal(covered, (only_torus[..., 3] > 0) | (only_sphere[..., 3] > 0))),
}
bpy.data.objects.remove(sphere)

# ---------------------------------- transforms against the CPU reference
parent = bpy.data.objects.new("parent", None)
bpy.context.collection.objects.link(parent)
parent.rotation_euler = (0.0, 0.0, 0.5)
torus.parent = parent
torus.location = (0.4, -0.3, 0.2)
torus.rotation_euler = (0.6, 0.1, -0.4)
torus.scale = (1.3, 1.3, 1.3)
bpy.context.view_layer.update()
matrix = np.array(torus.matrix_world, dtype=np.float64)
world_model = transforms.model_in_world(io.load_model(sample("torus.slim")), matrix)
transform = {}
for projection in ("perspective", "orthographic"):
    center = matrix[:3, 3]
    cam = Camera.framing(center, 2.4, width=W, height=H, projection=projection, direction=(0.2, 0.4, 1.0))
    _, (color, depth), stats = draw_frame(cam.view_matrix(), cam.projection_matrix(), [torus])
    gpu_mask = color[..., 3] > 0
    cpu = raycast.render(world_model, cam, node_ids=vp.CACHE.cutters[torus.session_uid].cut(
        addon.viewport.ViewSpec(cam.view_matrix() @ matrix, cam.projection_matrix(), W, H,
                                projection == "perspective"), vp.lod_settings_for(torus)).node_ids)
    both = gpu_mask & cpu["mask"]
    cpu_depth = window_depth(cpu["depth"], cam.projection_matrix())
    transform[projection] = {
        "iou": float(both.sum() / max((gpu_mask | cpu["mask"]).sum(), 1)),
        "pixels": int(gpu_mask.sum()),
        "depth_p99": float(np.quantile(np.abs(depth[both] - cpu_depth[both]), 0.99)),
    }
out["transform"] = transform
torus.parent = None
torus.matrix_world = Matrix.Identity(4)
bpy.data.objects.remove(parent)
bpy.context.view_layer.update()

# ------------------------------------------------------------- visibility
hidden = import_file(sample("sphere.slim"))
hidden.name = "hidden"
hidden.hide_set(True)
disabled = import_file(sample("sphere.slim"))
disabled.name = "disabled"
disabled.hide_viewport = True
excluded_collection = bpy.data.collections.new("excluded")
bpy.context.scene.collection.children.link(excluded_collection)
excluded = db.object_from_model(bpy.context, io.load_model(sample("sphere.slim")), "excluded")
for coll in list(excluded.users_collection):
    coll.objects.unlink(excluded)
excluded_collection.objects.link(excluded)
bpy.context.view_layer.layer_collection.children["excluded"].exclude = True
bpy.context.view_layer.update()
out["visible"] = sorted(o.name for o in vp.visible_slim_objects(bpy.context.view_layer))
torus.hide_set(True)
vp.CACHE.free()
_, (color, _), stats = draw_frame(view, proj)
out["all_hidden"] = {"stats": len(stats), "renderer_created": vp.CACHE.has_renderer,
                     "drawn_pixels": int((color[..., 3] > 0).sum())}
torus.hide_set(False)
for obj in (hidden, disabled, excluded):
    bpy.data.objects.remove(obj)

# -------------------------------------------------- culling and caching
cam = Camera.framing((0, 0, 0), 2.0, width=W, height=H)
view, proj = cam.view_matrix(), cam.projection_matrix()
vp.CACHE.free()
draw_frame(view, proj)
uploads = [vp.CACHE.renderer().upload_count]
draw_frame(view, proj)
uploads.append(vp.CACHE.renderer().upload_count)  # same data: no upload
linked = torus.copy()  # a linked duplicate shares the mesh
bpy.context.collection.objects.link(linked)
linked.location = (0.5, 0.5, 0.0)
bpy.context.view_layer.update()
_, _, stats = draw_frame(view, proj)
uploads.append(vp.CACHE.renderer().upload_count)  # two objects, one mesh: still one upload
model = db.model_from_object(torus)
db.write_model_to_mesh(torus.data, model.subset(np.arange(model.node_count)))  # new data version
draw_frame(view, proj)
uploads.append(vp.CACHE.renderer().upload_count)
out["uploads"] = uploads
out["linked_objects_drawn"] = len(stats)
# A script editing the arrays in place (no version bump) and tagging the mesh.
bits = np.empty(2 * len(torus.data.vertices), dtype=np.int32)
torus.data.attributes["slim_radius"].data.foreach_get("value", bits)
bits.view(np.float64)[:-2] *= 1.01
torus.data.attributes["slim_radius"].data.foreach_set("value", bits)
torus.data.update()
bpy.context.view_layer.update()
draw_frame(view, proj)
out["script_edit_uploads"] = vp.CACHE.renderer().upload_count - uploads[-1]
count = vp.CACHE.renderer().upload_count
torus.location = (0.0, 0.0, 50.0)  # behind the camera
linked.location = (40.0, 0.0, 0.0)  # far to the side
bpy.context.view_layer.update()
_, (color, _), stats = draw_frame(view, proj)
out["outside"] = {"culled": [s.culled for s in stats], "drawn": [s.drawn_nodes for s in stats],
                  "uploads": vp.CACHE.renderer().upload_count - count, "drawn_pixels": int((color[..., 3] > 0).sum())}
torus.location = (0.0, 0.0, 0.0)
mesh_uid = torus.data.session_uid
bpy.data.objects.remove(linked)
bpy.data.objects.remove(torus)
bpy.context.view_layer.update()  # the depsgraph handler drops the caches
out["freed_on_delete"] = {"models": mesh_uid in vp.CACHE.models, "renderer": mesh_uid in vp.CACHE.renderer()._models}

# ------------------------------------------------------ undo invalidates
torus = import_file(sample("torus.slim"))
draw_frame(view, proj)
before = vp.CACHE.renderer().upload_count
bpy.ops.ed.undo_push(message="drawn")
torus.location = (0.1, 0.0, 0.0)
bpy.ops.ed.undo_push(message="moved")
bpy.ops.ed.undo()
cached_after_undo = len(vp.CACHE.models)
_, (color, _), stats = draw_frame(view, proj)
out["undo"] = {"cached_after_undo": cached_after_undo, "uploads": vp.CACHE.renderer().upload_count - before,
               "drawn_pixels": int((color[..., 3] > 0).sum())}

# ---------------------------------------------------------- corrupt block
torus = bpy.data.objects["torus"]
broken = db.object_from_model(bpy.context, db.model_from_object(torus), "broken")
broken.data.attributes.remove(broken.data.attributes["slim_k03"])
torus.hide_set(True)
bpy.context.view_layer.update()
_, (color, depth), stats = draw_frame(view, proj)
out["corrupt"] = {"stats": [(s.error, s.drawn_nodes) for s in stats], "drawn_pixels": int((color[..., 3] > 0).sum()),
                  "panel_error": vp.stats_for(broken).error}
bpy.data.objects.remove(broken)
torus.hide_set(False)

# -------------------------------------------------- support sphere overlay
_, (plain, _), _ = draw_frame(view, proj, [torus])
torus.slim.show_support_spheres = True
_, (spheres, _), stats = draw_frame(view, proj, [torus])
torus.slim.show_support_spheres = False
out["support_spheres_changed_pixels"] = int(np.any(np.abs(spheres - plain) > 1e-3, axis=-1).sum())
out["stats"] = {"frames": stats[0].frames, "ms": stats[0].ms, "nodes": stats[0].nodes,
                "drawn_nodes": stats[0].drawn_nodes}

# --------------------------------------------------------- render preview
scene = bpy.context.scene
preview = {}
result, message = call_operator(bpy.ops.slim.render_preview, filepath=blender_side.out_path("none.png"))
preview["no_camera"] = {"result": result, "message": message}
cam_data = bpy.data.cameras.new("camera")
cam_obj = bpy.data.objects.new("camera", cam_data)
scene.collection.objects.link(cam_obj)
scene.camera = cam_obj
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 120, 90, 100
eye, target = Vector((2.5, -3.0, 2.0)), Vector((0.0, 0.0, 0.0))
cam_obj.location = eye
cam_obj.rotation_euler = (target - eye).to_track_quat('-Z', 'Y').to_euler()
cam_data.clip_start, cam_data.clip_end = 0.5, 20.0
for projection in ("perspective", "orthographic"):
    if projection == "perspective":
        cam_data.type, cam_data.sensor_fit, cam_data.angle_y = 'PERSP', 'VERTICAL', math.radians(35.0)
    else:
        cam_data.type, cam_data.sensor_fit, cam_data.ortho_scale = 'ORTHO', 'VERTICAL', 3.5
    bpy.context.view_layer.update()
    path = blender_side.out_path(f"preview_{projection}.png")
    result, message = call_operator(bpy.ops.slim.render_preview, filepath=path)
    entry = {"result": result, "message": message, "written": os.path.exists(path)}
    if entry["written"]:
        img = image_mod.read_png(path)
        reference = Camera(projection, tuple(eye), tuple(target), (0.0, 0.0, 1.0), 35.0, 3.5,
                           near=0.5, far=20.0, width=120, height=90)
        cpu = raycast.render(io.load_model(sample("torus.slim")), reference)
        gpu_mask = img[..., 3] > 127
        entry.update({
            "shape": list(img.shape),
            "iou": float((gpu_mask & cpu["mask"]).sum() / max((gpu_mask | cpu["mask"]).sum(), 1)),
            "pixels": int(gpu_mask.sum()),
            "shaded_levels": int(len(np.unique(img[gpu_mask][:, 0]))),
        })
    preview[projection] = entry
result, message = call_operator(bpy.ops.slim.render_preview, filepath=blender_side.out_path("no/such/dir/x.png"))
preview["bad_folder"] = {"result": result, "message": message}
torus.hide_render = True
path = blender_side.out_path("preview_hidden.png")
call_operator(bpy.ops.slim.render_preview, filepath=path)
preview["hide_render_pixels"] = int((image_mod.read_png(path)[..., 3] > 0).sum())
out["preview"] = preview

blender_side.write_json("result.json", out)
