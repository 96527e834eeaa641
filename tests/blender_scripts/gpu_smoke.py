"""Make the GPU usable in background mode (Workbench warm-up), draw one
triangle into an RGBA32F framebuffer and read it back; report the
backend, the renderer and the pixels to result.json."""

import sys

import bpy

import blender_side

blender_side.gpu_warmup()

import gpu
from gpu_extras.batch import batch_for_shader

size = 8
# An RGBA32F target of our own (GPUOffScreen read-back differs between versions).
target = gpu.types.GPUTexture((size, size), format="RGBA32F")
framebuffer = gpu.types.GPUFrameBuffer(color_slots=(target,))
shader = gpu.shader.from_builtin("UNIFORM_COLOR")
# A triangle covering the left half of the target (clip space x < 0).
batch = batch_for_shader(shader, "TRIS", {"pos": [(-1, -1, 0), (0, -1, 0), (0, 3, 0)]})
with framebuffer.bind():
    framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_identity()
        gpu.matrix.load_projection_matrix(gpu.matrix.get_projection_matrix().Identity(4))
        shader.uniform_float("color", (0.25, 0.5, 1.0, 1.0))
        batch.draw(shader)
    buffer = framebuffer.read_color(0, 0, size, size, 4, 0, "FLOAT")
buffer.dimensions = size * size * 4  # flatten first: see docs on read-back strides
pixels = list(buffer)
rows = [[pixels[(y * size + x) * 4:(y * size + x) * 4 + 4] for x in range(size)] for y in range(size)]

blender_side.write_json("result.json", {
    "blender": bpy.app.version_string,
    "background": bpy.app.background,
    "python": sys.version.split()[0],
    **blender_side.gpu_info(),
    "left_pixel": rows[size // 2][1],
    "right_pixel": rows[size // 2][size - 2],
})
