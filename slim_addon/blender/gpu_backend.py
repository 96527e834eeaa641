"""`render --backend gpu`: one model, one camera, buffers and stats.

    buffers, stats = render_model_gpu(model, camera, options)
    buffers, stats = render_model_gpu(model, camera, options, repeat=N)

buffers follow docs/RENDERING.md (mask, depth, position, normal, color,
weight; row 0 at the top), like core.raycast.render; stats =
{"nodes", "drawn_nodes", "ms_total", "ms_per_pass": {"pass1", "pass2",
"pass3"}, "ms_upload", "ms_readback", "device", ...}. Works in background
mode (`import bpy`, `blender -b`): the GPU context is made on first use.

With `repeat=N` the same frame is drawn N times the way the 3D view draws
it (viewport.py): into a frame slot, on the model's screen rectangle, then
composited with depth into a framebuffer of the image's size; the first
frame runs the passes, the others come from the frame cache. stats then
holds "ms_frames" (each frame's ms until the GPU is done) and
"cached_frames".
"""

from __future__ import annotations

import time

import numpy as np

from ..core.errors import SlimInputError
from ..core.render.camera import Camera
from ..core.model import SlimModel
from ..core.render.options import RenderOptions


MAX_REPEAT = 10_000
VIEWPORT_SLOT = ("render", 0)


def render_model_gpu(model: SlimModel, camera: Camera, options: RenderOptions | None = None,
                     node_ids: np.ndarray | None = None, repeat: int | None = None) -> tuple[dict, dict]:
    import bpy  # noqa: F401  (the gpu module needs bpy loaded first)
    import gpu

    from .gpu_context import ensure_gpu_context
    from .gpu_renderer import SlimGpuRenderer

    if repeat is not None and not (isinstance(repeat, (int, np.integer)) and 1 <= repeat <= MAX_REPEAT):
        raise SlimInputError(f"repeat must be a whole number of frames in 1..{MAX_REPEAT}, got {repeat!r}")
    model.validate()
    options = options or RenderOptions()
    ensure_gpu_context()
    renderer = SlimGpuRenderer()
    try:
        t0 = time.perf_counter()
        gpu_model = renderer.model("cli", 0, model)
        ms_upload = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        renderer.prepare(gpu_model, options, node_ids)
        # llvmpipe (and other drivers) finish compiling at the first draw with
        # a given state: an 8x8 frame takes that out of the timed one.
        renderer.render(gpu_model, camera.view_matrix(), camera.projection_matrix(), 8, 8, options,
                        node_ids=node_ids, timing=True, clip_planes=camera.clip_planes)
        ms_compile = (time.perf_counter() - t0) * 1e3
        if repeat is None:
            stats = renderer.render(gpu_model, camera.view_matrix(), camera.projection_matrix(), camera.width,
                                    camera.height, options, node_ids=node_ids, timing=True,
                                    clip_planes=camera.clip_planes)
        else:
            stats = _viewport_frames(renderer, gpu_model, camera, options, node_ids, int(repeat))
        t0 = time.perf_counter()
        buffers = renderer.read_buffers()
        stats["ms_readback"] = (time.perf_counter() - t0) * 1e3
    finally:
        renderer.free()
    stats["ms_upload"] = ms_upload
    stats["ms_compile"] = ms_compile
    stats["device"] = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"
    return buffers, stats


def _viewport_frames(renderer, gpu_model, camera: Camera, options, node_ids, repeat: int) -> dict:
    """The frame drawn `repeat` times as viewport.draw_objects draws it."""
    import gpu

    width, height = camera.width, camera.height
    color = gpu.types.GPUTexture((width, height), format="RGBA16F")
    depth = gpu.types.GPUTexture((width, height), format="DEPTH_COMPONENT32F")
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    frames, cached, first = [], 0, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        with framebuffer.bind():
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.viewport_set(0, 0, width, height)
            stats = renderer.render(gpu_model, camera.view_matrix(), camera.projection_matrix(), width, height,
                                    options, node_ids=node_ids, slot=VIEWPORT_SLOT, crop=True,
                                    clip_planes=camera.clip_planes)
            renderer.composite_to_viewport(VIEWPORT_SLOT)
            framebuffer.read_color(0, 0, 1, 1, 4, 0, "FLOAT")  # waits until the GPU is done
        frames.append((time.perf_counter() - t0) * 1e3)
        cached += bool(stats["cached"])
        first = first or dict(stats)
    return dict(first, ms_frames=frames, cached_frames=cached)
