"""One Blender version and GPU backend, as a user meets it in `blender -b`:
install the extension zip (argv[1]) and enable it, import the torus sample,
render the camera's view with slim.render_preview (no warm-up of our own:
the operator must make the GPU usable itself), and probe the depth
conventions the backend applies to our shaders. Writes result.json and
preview.png for tests/test_versions.py.

The depth probe draws one quad into a DEPTH_COMPONENT32F target four ways
and reads the depth back: clip-space z/w = 0.0 and 0.5 from the vertex
shader (OpenGL maps -1..1 to 0..1, so 0.5 and 0.75; a backend that left
Vulkan's own 0..1 clip range unremapped would give 0.0 and 0.5), and
gl_FragDepth = 0.25 from the fragment shader with and without
GPUShaderCreateInfo.depth_write (4.5+) declared.
"""

import math
import os
import sys

import bpy
from mathutils import Vector

import blender_side

MODULE = "bl_ext.user_default.slim_surfaces"
SAMPLE = os.path.join(os.environ["SLIM_REPO"], "sample_models", "torus.slim")
WIDTH, HEIGHT = 160, 120
PROBE = 4


def install(zip_path) -> dict:
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    module = sys.modules.get(MODULE)
    return {"result": sorted(result), "enabled": MODULE in bpy.context.preferences.addons,
            "register_ran": getattr(module, "__addon_enabled__", False) is True,
            "operators": sorted(name for name in dir(bpy.ops.slim) if not name.startswith("_"))}


def preview() -> dict:
    bpy.ops.import_scene.slim(filepath=SAMPLE)
    torus = bpy.context.view_layer.objects.active
    scene = bpy.context.scene
    camera = bpy.data.objects.new("probe_camera", bpy.data.cameras.new("probe_camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    eye, target = Vector((2.5, -3.0, 2.0)), Vector((0.0, 0.0, 0.0))
    camera.location = eye
    camera.rotation_euler = (target - eye).to_track_quat('-Z', 'Y').to_euler()
    camera.data.sensor_fit, camera.data.angle_y = 'VERTICAL', math.radians(35.0)
    camera.data.clip_start, camera.data.clip_end = 0.5, 20.0
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = WIDTH, HEIGHT, 100
    for name in ("Cube", "Light", "Camera"):  # only the SLIM object in the picture
        if name in bpy.data.objects:
            bpy.data.objects.remove(bpy.data.objects[name])
    path = blender_side.out_path("preview.png")
    try:
        result, message = sorted(bpy.ops.slim.render_preview(filepath=path, transparent=True)), ""
    except RuntimeError as exc:  # an operator that reports ERROR raises in a script
        result, message = ["CANCELLED"], str(exc)
    return {"torus": [torus.name, torus.slim.node_count], "result": result, "message": message,
            "written": os.path.exists(path), "size": [WIDTH, HEIGHT]}


def depth_probe() -> dict:
    import gpu
    from gpu_extras.batch import batch_for_shader

    color = gpu.types.GPUTexture((PROBE, PROBE), format='RGBA32F')
    depth = gpu.types.GPUTexture((PROBE, PROBE), format='DEPTH_COMPONENT32F')
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)

    def shader(z_clip: float, frag_depth: float | None, declare: bool):
        info = gpu.types.GPUShaderCreateInfo()
        info.define("Z_CLIP", repr(z_clip))
        if frag_depth is not None:
            info.define("FRAG_DEPTH", repr(frag_depth))
            if declare:
                info.depth_write("ANY")
        info.vertex_in(0, 'VEC2', "pos")
        info.fragment_out(0, 'VEC4', "out_color")
        info.vertex_source("void main()\n{\n  gl_Position = vec4(pos, Z_CLIP, 1.0);\n}\n")
        info.fragment_source("void main()\n{\n  out_color = vec4(1.0);\n#ifdef FRAG_DEPTH\n"
                             "  gl_FragDepth = FRAG_DEPTH;\n#endif\n}\n")
        return gpu.shader.create_from_info(info)

    def draw(z_clip, frag_depth=None, declare=False):
        program = shader(z_clip, frag_depth, declare)
        batch = batch_for_shader(program, 'TRI_STRIP', {"pos": [(-1, -1), (1, -1), (-1, 1), (1, 1)]})
        with framebuffer.bind():
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set('ALWAYS')
            gpu.state.depth_mask_set(True)
            batch.draw(program)
            gpu.state.depth_test_set('NONE')
            gpu.state.depth_mask_set(False)
            values = framebuffer.read_depth(0, 0, PROBE, PROBE)
        values.dimensions = PROBE * PROBE
        values = list(values)
        return sum(values) / len(values)

    has_depth_write = hasattr(gpu.types.GPUShaderCreateInfo, "depth_write")
    return {
        "vertex_z0": draw(0.0),
        "vertex_z05": draw(0.5),
        "frag_depth_declared": draw(0.0, 0.25, True) if has_depth_write else None,
        "frag_depth_undeclared": draw(0.0, 0.25, False),
        "has_depth_write": has_depth_write,
    }


report = {"blender": bpy.app.version_string, "python": sys.version.split()[0],
          "install": install(sys.argv[1])}
report["preview"] = preview()
report["gpu"] = blender_side.gpu_info()
report["depth"] = depth_probe()
blender_side.write_json("result.json", report)
