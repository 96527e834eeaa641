"""`render --backend gpu`: one model, one camera, buffers and stats.

    buffers, stats = render_model_gpu(model, camera, options)

buffers follow docs/RENDERING.md (mask, depth, position, normal, color,
weight; row 0 at the top), like core.raycast.render; stats =
{"nodes", "drawn_nodes", "ms_total", "ms_per_pass": {"pass1", "pass2",
"pass3"}, "ms_upload", "ms_readback", "device", ...}. Works in background
mode (`import bpy`, `blender -b`): the GPU context is made on first use.
"""

from __future__ import annotations

import time

import numpy as np

from ..core.render.camera import Camera
from ..core.model import SlimModel
from ..core.render.options import RenderOptions


def render_model_gpu(model: SlimModel, camera: Camera, options: RenderOptions | None = None,
                     node_ids: np.ndarray | None = None) -> tuple[dict, dict]:
    import bpy  # noqa: F401  (the gpu module needs bpy loaded first)
    import gpu

    from .gpu_context import ensure_gpu_context
    from .gpu_renderer import SlimGpuRenderer

    model.validate()
    options = options or RenderOptions()
    ensure_gpu_context()
    renderer = SlimGpuRenderer()
    try:
        t0 = time.perf_counter()
        gpu_model = renderer.model("cli", 0, model)
        ms_upload = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        renderer.prepare(gpu_model, options)
        # llvmpipe (and other drivers) finish compiling at the first draw with
        # a given state: an 8x8 frame takes that out of the timed one.
        renderer.render(gpu_model, camera.view_matrix(), camera.projection_matrix(), 8, 8, options,
                        node_ids=node_ids, timing=True)
        ms_compile = (time.perf_counter() - t0) * 1e3
        stats = renderer.render(gpu_model, camera.view_matrix(), camera.projection_matrix(), camera.width,
                                camera.height, options, node_ids=node_ids, timing=True)
        t0 = time.perf_counter()
        buffers = renderer.read_buffers()
        stats["ms_readback"] = (time.perf_counter() - t0) * 1e3
    finally:
        renderer.free()
    stats["ms_upload"] = ms_upload
    stats["ms_compile"] = ms_compile
    stats["device"] = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"
    return buffers, stats
