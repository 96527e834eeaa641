"""The vertex batches the GPU passes draw (the `corner` inputs of
gpu_shaders/slim_screen_vert.glsl and slim_node_vert.glsl)."""

from __future__ import annotations

import numpy as np

from ..gpu.contract import QUADS_PER_INSTANCE


def screen_batch():
    """One full-screen quad (pass 3 and the composite)."""
    import gpu

    fmt = gpu.types.GPUVertFormat()
    fmt.attr_add(id="corner", comp_type="F32", len=2, fetch_mode="FLOAT")
    vbo = gpu.types.GPUVertBuf(fmt, 4)
    vbo.attr_fill("corner", ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)))
    return gpu.types.GPUBatch(type="TRI_STRIP", buf=vbo)


def node_batch(single_triangles: bool):
    """QUADS_PER_INSTANCE nodes; corner = (x, y, node slot) with x, y the
    corner's place in the node's rectangle: a quad of two triangles, or one
    triangle (0,0) (2,0) (0,2) around the rectangle."""
    import gpu

    corners = np.array([[0, 0], [2, 0], [0, 2]] if single_triangles else [[0, 0], [1, 0], [0, 1], [1, 1]],
                       dtype=np.float32)
    slots = np.repeat(np.arange(QUADS_PER_INSTANCE, dtype=np.float32), len(corners))
    xy = np.tile(corners, (QUADS_PER_INSTANCE, 1))
    fmt = gpu.types.GPUVertFormat()
    fmt.attr_add(id="corner", comp_type="F32", len=3, fetch_mode="FLOAT")
    vbo = gpu.types.GPUVertBuf(fmt, len(slots))
    vbo.attr_fill("corner", np.column_stack([xy, slots]))
    if single_triangles:
        return gpu.types.GPUBatch(type="TRIS", buf=vbo)
    base = 4 * np.arange(QUADS_PER_INSTANCE)[:, None]
    tris = (base + np.array([[0, 1, 2], [2, 1, 3]]).reshape(1, 6)).reshape(-1, 3)
    ibo = gpu.types.GPUIndexBuf(type="TRIS", seq=tris.astype(np.int32))
    return gpu.types.GPUBatch(type="TRIS", buf=vbo, elem=ibo)
