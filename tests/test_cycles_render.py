"""A polygonized SLIM renders in Cycles (CPU, background bpy) with the same
silhouette as the CPU reference ray caster of the SLIM itself."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

import blender_runner
from slim_addon.core import shapes
from slim_addon.core.camera import Camera
from slim_addon.core.mesh_io import write_mesh
from slim_addon.core.polygonize import polygonize

SIZE = 96

# Runs in a fresh bpy process: import the PLY into an empty scene, match the
# camera, render with Cycles on the CPU and save the alpha coverage.
CYCLES_SCRIPT = textwrap.dedent('''
    import json, math, os, sys
    import bpy
    import numpy as np
    from mathutils import Matrix

    mesh_path, camera_path = sys.argv[1], sys.argv[2]
    out = os.environ["SLIM_OUT"]
    cam = json.load(open(camera_path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=mesh_path)
    obj = bpy.context.selected_objects[0]
    scene = bpy.context.scene
    data = bpy.data.cameras.new("cam")
    data.type = "PERSP"
    data.sensor_fit = "VERTICAL"
    data.angle_y = math.radians(cam["fov_y_deg"])
    data.clip_start, data.clip_end = cam["near"], cam["far"]
    camera = bpy.data.objects.new("cam", data)
    scene.collection.objects.link(camera)
    camera.matrix_world = Matrix(cam["view_matrix"]).inverted()
    scene.camera = camera
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    scene.collection.objects.link(sun)
    sun.rotation_euler = (0.6, 0.2, 0.4)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 4
    scene.cycles.use_denoising = False
    scene.cycles.filter_width = 0.01  # sample at the pixel centres, like the ray caster
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = cam["width"], cam["height"]
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = os.path.join(out, "cycles.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(cam["height"], cam["width"], 4)
    np.save(os.path.join(out, "alpha.npy"), pixels[::-1, :, 3])  # row 0 at the top
    json.dump({"faces": len(obj.data.polygons), "vertices": len(obj.data.vertices)},
              open(os.path.join(out, "result.json"), "w"))
''')


def test_cycles_silhouette_of_the_mesh_matches_the_reference_render(tmp_path):
    reason = blender_runner.venv_missing_reason(blender_runner.VENV50)
    if reason:
        pytest.skip(reason)
    from slim_addon.core.raycast import render

    model = shapes.torus(major=1.0, minor=0.4, n_nodes=800, levels=1)
    mesh = polygonize(model, 0.03)
    mesh_path = tmp_path / "torus.ply"
    write_mesh(mesh_path, mesh.vertices, mesh.faces, mesh.normals)
    camera = Camera.framing((0.0, 0.0, 0.0), 1.45, SIZE, SIZE, direction=(0.3, 0.9, 0.6))  # torus extent 1.4
    camera_path = tmp_path / "camera.json"
    camera_path.write_text(json.dumps({**camera.to_json(), "width": SIZE, "height": SIZE,
                                       "view_matrix": camera.view_matrix().tolist()}))
    script = tmp_path / "cycles_render.py"
    script.write_text(CYCLES_SCRIPT)

    run = blender_runner.run_bpy(script, mesh_path, camera_path, out_dir=tmp_path / "out").check()
    result = run.json()
    assert result["faces"] == len(mesh.faces) and result["vertices"] == len(mesh.vertices)
    cycles_mask = np.load(tmp_path / "out" / "alpha.npy") > 0.5
    reference_mask = render(model, camera)["mask"]
    assert reference_mask.sum() > 0.3 * SIZE * SIZE  # the torus fills the frame
    iou = (cycles_mask & reference_mask).sum() / (cycles_mask | reference_mask).sum()
    print(f"IoU {iou:.4f}, {cycles_mask.sum()} vs {reference_mask.sum()} pixels")
    assert iou >= 0.98, iou
