"""Issue 8 in Blender (bpy 5.0.1, in a fresh process): a model placed 1e3,
1e5 and 1e7 from the origin and scaled 1e-4 and 1e4 through its OBJECT
TRANSFORM, drawn by the viewport code (viewport.draw_objects: view matrix
x matrix_world), against the float64 reference on the model moved in the
file; data blocks corrupted by a bad script (arrays of the wrong length
and the like) draw nothing and report, healthy objects beside them still
draw; fuzzed model files fail to import and leave bpy.data as it was.

tests/test_blender_viewport.py and test_blender_datablock.py already cover
ordinary transforms, a missing attribute and the messages of corrupt
blocks; tests/test_blender_io.py missing, truncated and garbage files.

This file is also the Blender-side script (run as __main__ inside bpy).
"""

import os
import sys

W = H = 64
TRANSFORMS = {  # name: (location, uniform scale); float32-exact values
    "location 1e3": ((1000.0, -500.0, 250.0), 1.0),
    "location 1e5": ((1e5, -5e4, 2.5e4), 1.0),
    "location 1e7": ((1e7, -5e6, 2.5e6), 1.0),
    "scale 1e-4": ((0.0, 0.0, 0.0), 1e-4),
    "scale 1e4": ((0.0, 0.0, 0.0), 1e4),
}


# ======================================================== Blender side
def blender_main() -> None:
    import bpy
    import bmesh  # after bpy
    import numpy as np

    import blender_side
    from slim_integration import call_operator, data_counts, fresh_file, load_addon

    addon = load_addon("repo")
    vp, db = addon.viewport, addon.datablock
    from slim_addon.core.formats import slim as format_slim
    from slim_addon.core.render import raycast
    from slim_verify import stability

    fresh_file()
    addon.gpu_context.ensure_gpu_context()
    import gpu

    keep = []

    def draw(objects, cam):
        color = gpu.types.GPUTexture((W, H), format='RGBA32F')
        depth = gpu.types.GPUTexture((W, H), format='DEPTH_COMPONENT32F')
        keep[:] = [color, depth]
        fb = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
        with fb.bind():
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.viewport_set(0, 0, W, H)
            stats = vp.draw_objects(objects, cam.view_matrix(), cam.projection_matrix(), W, H)
            pixels = fb.read_color(0, 0, W, H, 4, 0, 'FLOAT')
        pixels.dimensions = W * H * 4
        drawn = int((np.array(pixels, dtype=np.float32).reshape(H, W, 4)[..., 3] > 0).sum())
        return stats, drawn

    out = {"blender": bpy.app.version_string}

    # ------------------------------------------- far and scaled by transform
    model = stability.unit_sphere(200)
    obj = db.object_from_model(bpy.context, model, "sphere")
    transforms = {}
    for name, (location, scale) in TRANSFORMS.items():
        obj.location = location
        obj.scale = (scale, scale, scale)
        bpy.context.view_layer.update()
        offset = np.array(obj.matrix_world, dtype=np.float64)[:3, 3]
        cam = stability.framing(offset, scale, size=W)
        stats, drawn = draw([obj], cam)
        got = vp.CACHE.renderer().read_buffers()
        ref = raycast.render(model.transformed(scale, offset), cam, dtype=np.float64)
        m = stability.compare_buffers(got, ref, 2.0 * scale, stability.GPU_BOUND)
        transforms[name] = {"error": stats[0].error, "drawn": drawn, "covered": m.covered,
                            "depth_worst": m.depth_worst, "normal_worst": m.normal_worst, "nan": m.nan_count,
                            "failures": stability.judge(m, stability.GPU_BOUND),
                            "offset_exact": bool(np.array_equal(offset, np.float32(location)))}
    out["transforms"] = transforms
    bpy.data.objects.remove(obj)

    # ------------------------------------------------------- corrupt blocks
    def bmesh_edit(change):
        def damage(mesh):
            bm = bmesh.new()
            bm.from_mesh(mesh)
            bm.verts.ensure_lookup_table()
            change(bm)
            bm.to_mesh(mesh)
            bm.free()
        return damage

    def set_ints(name, index, value):
        def damage(mesh):
            values = np.empty(len(mesh.vertices), dtype=np.int32)
            mesh.attributes[name].data.foreach_get("value", values)
            values[index] = value
            mesh.attributes[name].data.foreach_set("value", values)
        return damage

    def retype(mesh):  # the radius stored as float32, as a careless script would
        mesh.attributes.remove(mesh.attributes["slim_radius"])
        mesh.attributes.new("slim_radius", 'FLOAT', 'POINT')

    damages = {
        "vertex deleted": bmesh_edit(lambda bm: bmesh.ops.delete(bm, geom=[bm.verts[5]], context='VERTS')),
        "vertices added": bmesh_edit(lambda bm: [bm.verts.new((0.0, 0.0, float(i))) for i in range(3)]),
        "node count too large": lambda mesh: mesh.__setitem__("slim_node_count", len(mesh.vertices) + 5),
        "radius of the wrong type": retype,
        "degree 9": set_ints("slim_degree", 4, 9),
        "parent cycle": lambda mesh: (set_ints("slim_parent", 0, 1)(mesh), set_ints("slim_parent", 1, 0)(mesh)),
    }
    good = db.object_from_model(bpy.context, model, "good")
    good.location = (3.0, 0.0, 0.0)
    cam = stability.framing((1.5, 0.0, 0.0), 2.6, size=W)
    corrupt = {}
    for name, damage in damages.items():
        bad = db.object_from_model(bpy.context, model, "bad")
        damage(bad.data)
        bad.data.update()
        bpy.context.view_layer.update()
        try:
            stats, drawn_both = draw([good, bad], cam)
            _, drawn_bad = draw([bad], cam)
            corrupt[name] = {"raised": "", "good_error": stats[0].error, "bad_error": stats[1].error,
                             "drawn_both": drawn_both, "drawn_bad": drawn_bad,
                             "panel": vp.stats_for(bad).error, "drawn_nodes": stats[1].drawn_nodes}
        except Exception as exc:  # the test fails on this
            corrupt[name] = {"raised": f"{type(exc).__name__}: {exc}"}
        bpy.data.objects.remove(bad)
    _, drawn_good = draw([good], cam)
    out["corrupt"], out["drawn_good_alone"] = corrupt, drawn_good

    # ------------------------------------------ fuzzed files do not import
    from slim_verify.fuzz_cases import mutate, small_model

    rng = np.random.default_rng(8)
    seed_bytes = format_slim.encode(small_model())
    folder = blender_side.out_path("fuzzed")
    os.makedirs(folder, exist_ok=True)
    imports = []
    fresh_file()
    before = data_counts()
    names = sorted(o.name for o in bpy.data.objects)
    tried = 0
    while len(imports) < 12 and tried < 500:
        tried += 1
        data = mutate(seed_bytes, rng, ".slim")
        try:
            format_slim.decode(data)
            continue  # still valid: not a failing import
        except addon.errors.SlimFormatError:
            pass
        path = os.path.join(folder, f"fuzzed{len(imports)}.slim")
        with open(path, "wb") as fh:
            fh.write(data)
        result, message = call_operator(bpy.ops.import_scene.slim, 'EXEC_DEFAULT', True, filepath=path)
        imports.append({"result": result, "message": message, "file": os.path.basename(path),
                        "unchanged": data_counts() == before and sorted(o.name for o in bpy.data.objects) == names})
    out["fuzzed_imports"] = imports
    blender_side.write_json("result.json", out)


if __name__ == "__main__":
    blender_main()
else:
    import pytest

    from slim_verify.blender_runner import REPO

    @pytest.fixture(scope="module")
    def report(tmp_path_factory):
        from slim_verify import blender_runner

        reason = blender_runner.venv_missing_reason(blender_runner.VENV50)
        if reason:
            pytest.skip(reason)
        out = tmp_path_factory.mktemp("stability_blender")
        run = blender_runner.run_bpy(REPO / "tests" / "test_stability_blender.py", out_dir=out).check()
        r = run.json()
        assert r["blender"].startswith("5.0")
        return r

    @pytest.mark.parametrize("name", list(TRANSFORMS))
    def test_object_transform_meets_the_gpu_bounds(report, name):
        t = report["transforms"][name]
        assert t["offset_exact"] and t["error"] == ""
        assert t["drawn"] > 1000 and t["covered"] > 1000
        assert t["failures"] == [], t
        assert t["nan"] == 0 and t["depth_worst"] < 1e-4 and t["normal_worst"] < 1.0

    @pytest.mark.parametrize("name", ["vertex deleted", "vertices added", "node count too large",
                                      "radius of the wrong type", "degree 9", "parent cycle"])
    def test_corrupt_block_draws_nothing_and_reports(report, name):
        c = report["corrupt"][name]
        assert c["raised"] == ""
        assert c["drawn_bad"] == 0 and c["drawn_nodes"] == 0
        assert c["bad_error"].startswith("SLIM data of mesh ") and c["panel"] == c["bad_error"]
        # The healthy object beside it still draws (about half the frame).
        assert c["good_error"] == "" and c["drawn_both"] == report["drawn_good_alone"] > 300

    def test_fuzzed_files_fail_to_import_and_change_nothing(report):
        imports = report["fuzzed_imports"]
        assert len(imports) == 12
        for item in imports:
            assert item["result"] == ["CANCELLED"] and item["unchanged"], item
            assert item["file"] in item["message"]
