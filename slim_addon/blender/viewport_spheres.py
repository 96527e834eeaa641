"""The support-sphere overlay of the viewport (a debugging aid): three
great circles per drawn node, in model space, depth-tested against the
scene. Batches are kept per mesh while its data version and drawn set stay
the same (viewport.ViewportCache.sphere_batches)."""

from __future__ import annotations

import numpy as np

SPHERE_OVERLAY_MAX_NODES = 50_000
SPHERE_SEGMENTS = 24
SPHERE_COLOR = (0.35, 0.75, 1.0, 0.6)


def draw_support_spheres(batches: dict, mesh_uid, version, model, node_ids, model_view, proj) -> None:
    """Draw the overlay of `node_ids` (the first SPHERE_OVERLAY_MAX_NODES)
    of `model` into the bound framebuffer; `batches` caches the batch per
    mesh as (version, ids, batch)."""
    import gpu
    from gpu_extras.batch import batch_for_shader

    ids = np.asarray(node_ids)[:SPHERE_OVERLAY_MAX_NODES]
    cached = batches.get(mesh_uid)
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    if cached is None or cached[0] != version or not np.array_equal(cached[1], ids):
        angles = np.linspace(0.0, 2 * np.pi, SPHERE_SEGMENTS + 1)
        ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        circles = np.zeros((3, SPHERE_SEGMENTS + 1, 3))
        circles[0, :, [0, 1]] = ring.T
        circles[1, :, [1, 2]] = ring.T
        circles[2, :, [2, 0]] = ring.T
        segments = np.stack([circles[:, :-1], circles[:, 1:]], axis=2).reshape(-1, 3)  # LINES pairs
        points = model.centers[ids, None, :] + model.radii[ids, None, None] * segments[None]
        batch = batch_for_shader(shader, 'LINES', {"pos": points.reshape(-1, 3).astype(np.float32)})
        cached = batches[mesh_uid] = (version, ids.copy(), batch)
    saved = gpu.state.depth_test_get(), gpu.state.blend_get()
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_matrix(_to_matrix(model_view))
        gpu.matrix.load_projection_matrix(_to_matrix(proj))
        gpu.state.depth_test_set('LESS_EQUAL')
        gpu.state.blend_set('ALPHA')
        shader.bind()
        shader.uniform_float("color", SPHERE_COLOR)
        cached[2].draw(shader)
    gpu.state.depth_test_set(saved[0])
    gpu.state.blend_set(saved[1])


def _to_matrix(array):
    from mathutils import Matrix

    return Matrix(np.asarray(array, dtype=np.float64).tolist())
