"""Render a polygonized SLIM (a PLY or OBJ mesh) with Cycles on the CPU.

Runs inside a bpy process of its own (the `bpy` module's state is global):

    python slim_addon/cli/cycles_render.py MESH CAMERA.json OUTDIR [--samples N]

CAMERA.json is a core.camera.Camera as `Camera.to_json()` writes it, plus
"width" and "height". The script renders an otherwise empty scene (the mesh,
a sun, a transparent film) and writes OUTDIR/cycles.png (RGBA),
OUTDIR/alpha.npy (coverage, row 0 at the top, like the SLIM renderers'
masks) and OUTDIR/result.json (vertices, faces, seconds, samples). It uses
only bpy, mathutils and numpy, so it runs as a plain script (the demo,
tests/test_cycles_render.py) without importing the add-on.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import bpy
import numpy as np
from mathutils import Matrix, Vector


def camera_matrix_world(cam: dict) -> Matrix:
    """Blender's camera looks down its -Z with +Y up: the inverse of the
    OpenGL view matrix of core.camera.Camera (same basis as Camera.basis)."""
    eye, target, up = Vector(cam["eye"]), Vector(cam["target"]), Vector(cam["up"])
    forward = (target - eye).normalized()
    right = forward.cross(up).normalized()
    true_up = right.cross(forward)
    m = Matrix.Identity(4)
    for row in range(3):
        m[row][0], m[row][1], m[row][2], m[row][3] = right[row], true_up[row], -forward[row], eye[row]
    return m


def setup_scene(mesh_path: str, cam: dict, samples: int = 4):
    """An empty scene holding the mesh, the camera and a sun; Cycles on the
    CPU, few samples, no denoising, a narrow pixel filter (coverage sampled
    at the pixel centres, as the SLIM ray casters do), transparent film.
    Returns the imported mesh object."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if mesh_path.lower().endswith(".obj"):
        bpy.ops.wm.obj_import(filepath=mesh_path, forward_axis='Y', up_axis='Z')
    else:
        bpy.ops.wm.ply_import(filepath=mesh_path, forward_axis='Y', up_axis='Z')
    obj = bpy.context.selected_objects[0]
    scene = bpy.context.scene
    data = bpy.data.cameras.new("camera")
    data.sensor_fit = 'VERTICAL'
    if cam.get("projection", "perspective") == "orthographic":
        data.type = 'ORTHO'
        data.ortho_scale = float(cam["ortho_height"])
    else:
        data.type = 'PERSP'
        data.angle_y = math.radians(float(cam["fov_y_deg"]))
    data.clip_start, data.clip_end = float(cam["near"]), float(cam["far"])
    camera = bpy.data.objects.new("camera", data)
    scene.collection.objects.link(camera)
    camera.matrix_world = camera_matrix_world(cam)
    scene.camera = camera
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", 'SUN'))
    scene.collection.objects.link(sun)
    sun.rotation_euler = (0.6, 0.2, 0.4)
    scene.world = bpy.data.worlds.new("world")  # a dim ambient term, so the side away from the sun is not black
    scene.world.color = (0.3, 0.3, 0.3)
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = int(samples)
    scene.cycles.use_denoising = False
    scene.cycles.filter_width = 0.01
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = int(cam["width"]), int(cam["height"])
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGBA'
    return obj


def render(mesh_path: str, cam: dict, outdir: str, samples: int = 4) -> dict:
    t0 = time.perf_counter()
    obj = setup_scene(mesh_path, cam, samples)
    scene = bpy.context.scene
    scene.render.filepath = os.path.join(outdir, "cycles.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(int(cam["height"]), int(cam["width"]), 4)
    alpha = pixels[::-1, :, 3]  # Blender's rows start at the bottom
    np.save(os.path.join(outdir, "alpha.npy"), alpha)
    return {"image": scene.render.filepath, "vertices": len(obj.data.vertices), "faces": len(obj.data.polygons),
            "samples": int(samples), "covered_pixels": int(np.count_nonzero(alpha > 0.5)),
            "seconds": time.perf_counter() - t0, "blender": bpy.app.version_string}


def main(argv) -> int:
    parser = argparse.ArgumentParser(prog="cycles_render.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("mesh")
    parser.add_argument("camera")
    parser.add_argument("outdir")
    parser.add_argument("--samples", type=int, default=4)
    args = parser.parse_args(argv)
    with open(args.camera, encoding="utf-8") as stream:
        cam = json.load(stream)
    result = render(os.path.abspath(args.mesh), cam, os.path.abspath(args.outdir), args.samples)
    path = os.path.join(args.outdir, "result.json")
    with open(path + ".tmp", "w", encoding="utf-8") as stream:
        json.dump(result, stream, indent=1)
    os.replace(path + ".tmp", path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
