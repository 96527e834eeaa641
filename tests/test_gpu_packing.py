"""The CPU side of the GPU renderer, without a GPU: node-texture packing
(node_textures.py) and the float64 per-frame uniforms (gpu_frame.py)."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.gpu.frame import FRAME_FIELDS, frame_geometry, frame_uniforms
from slim_addon.gpu.node_textures import MAX_TEXTURE_SIDE, STRIDE_FOR_DEGREE, pack_index, pack_nodes
from slim_verify import shapes
from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimInputError
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_COEFFS, evaluate, gradient


def _random_model(n, degree, seed=0, offset=(0.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    coeffs = np.zeros((n, 20))
    coeffs[:, :N_COEFFS[degree]] = rng.normal(size=(n, N_COEFFS[degree])) * rng.uniform(1e-3, 1e3, (n, 1))
    return SlimModel(rng.normal(size=(n, 3)) + offset, rng.uniform(0.1, 1.0, n), np.full(n, degree), coeffs)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_node_texture_layout(degree):
    model = _random_model(50, degree, offset=(1e4, 0, 0))
    packed = pack_nodes(model)
    stride = STRIDE_FOR_DEGREE[degree]
    assert packed.stride == stride and packed.max_degree == degree
    lo, hi = model.bounds()
    np.testing.assert_allclose(packed.anchor, 0.5 * (lo + hi))
    texels = packed.data.reshape(-1, stride, 4)[:model.node_count]
    np.testing.assert_allclose(texels[:, 0, :3], model.centers - packed.anchor, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(texels[:, 0, 3], model.radii, rtol=1e-6)
    coeffs = texels[:, 1:, :].reshape(len(texels), -1)[:, :N_COEFFS[degree]].astype(np.float64)
    # A positive factor per node, at most 1 in magnitude: same zero set, same
    # gradient direction and sign.
    ratio = coeffs / model.coeffs[:, :N_COEFFS[degree]]
    assert np.all(ratio > 0) and np.allclose(ratio, ratio[:, :1], rtol=1e-6)
    assert np.abs(coeffs).max() <= 1.0 + 1e-6
    u = np.random.default_rng(1).normal(size=(len(texels), 3)) * 0.3
    full = np.zeros((len(texels), 20))
    full[:, :coeffs.shape[1]] = coeffs
    np.testing.assert_allclose(np.sign(evaluate(full, u)), np.sign(evaluate(model.coeffs, u)))
    g_packed, g_model = gradient(full, u), gradient(model.coeffs, u)
    np.testing.assert_allclose(g_packed / np.linalg.norm(g_packed, axis=1, keepdims=True),
                               g_model / np.linalg.norm(g_model, axis=1, keepdims=True), atol=1e-5)


def test_node_texture_rows_stay_within_the_texture_limit():
    n = MAX_TEXTURE_SIDE // 4 + 37  # more nodes than one row of quadrics holds
    model = _random_model(n, 2)
    packed = pack_nodes(model)
    assert packed.width <= MAX_TEXTURE_SIDE and packed.height == 2
    assert packed.nodes_per_row * packed.stride == packed.width
    last = n - 1
    row, col = divmod(last, packed.nodes_per_row)
    np.testing.assert_allclose(packed.data[row, col * 4, 3], model.radii[last], rtol=1e-6)


def test_index_texture():
    index = pack_index(np.array([5, 0, 3]), 6)
    assert index.count == 3 and index.width == 3 and index.data.tolist() == [[5.0, 0.0, 3.0]]
    big = pack_index(np.arange(MAX_TEXTURE_SIDE + 5), MAX_TEXTURE_SIDE + 5)
    assert big.data.shape == (2, MAX_TEXTURE_SIDE) and big.data[1, 4] == MAX_TEXTURE_SIDE + 4
    empty = pack_index(np.zeros(0, dtype=np.int64), 4)
    assert empty.count == 0
    for bad in (np.array([6]), np.array([-1]), np.array([[1]]), np.array([0.5])):
        with pytest.raises(SlimInputError, match="node_ids"):
            pack_index(bad, 6)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_frame_rays_match_the_camera(projection):
    anchor = np.array([10.0, -5.0, 2.0])
    cam = Camera(projection, eye=(13.0, -3.0, 6.0), target=tuple(anchor), up=(0, 0, 1), fov_y_deg=45,
                 ortho_height=4.0, near=0.3, far=30.0, width=64, height=48)
    geom = frame_geometry(cam.view_matrix(), cam.projection_matrix(), anchor)
    nx, ny = cam.pixel_ndc()
    o, d = geom.rays(nx, ny)
    o_cam, d_cam = cam.pixel_rays()
    np.testing.assert_allclose(o + anchor, o_cam, atol=1e-9)
    np.testing.assert_allclose(d, d_cam, atol=1e-12)
    assert geom.perspective == cam.is_perspective
    assert geom.near == pytest.approx(cam.near) and geom.far == pytest.approx(cam.far)
    np.testing.assert_allclose(geom.eye + anchor, cam.eye, atol=1e-9)
    points = o_cam + 2.5 * d_cam
    depth = np.concatenate([points - anchor, np.ones(points.shape[:2] + (1,))], axis=-1) @ geom.depth_row
    np.testing.assert_allclose(depth, cam.depth_of(points), atol=1e-9)


def test_frame_uniforms_layout():
    model = shapes.sphere(n_nodes=50, levels=1)
    packed = pack_nodes(model)
    cam = Camera.framing((0, 0, 0), 1.0, 32, 32)
    geom = frame_geometry(cam.view_matrix(), cam.projection_matrix(), packed.anchor)
    block = frame_uniforms(geom, 32, 32, packed.box_lo, packed.box_hi, packed.nodes_per_row, 50, 50)
    assert block.shape == (len(FRAME_FIELDS), 4) and block.dtype == np.float32
    clip = block[FRAME_FIELDS.index("clip")]
    assert clip[0] == pytest.approx(cam.near) and clip[1] == pytest.approx(cam.far)
    # The depth buffer's range holds the whole model.
    dist = np.linalg.norm(np.array(cam.eye))
    assert clip[2] <= dist - 1.0 and clip[2] + 1.0 / clip[3] >= dist + 1.0
    assert block[FRAME_FIELDS.index("counts")][2] == pytest.approx(0.5)
    with pytest.raises(SlimInputError, match="shading"):
        frame_uniforms(geom, 32, 32, packed.box_lo, packed.box_hi, 1, 1, 1, shading="toon")


def test_frame_geometry_rejects_bad_matrices():
    cam = Camera()
    view, proj = cam.view_matrix(), cam.projection_matrix()
    singular = view.copy()
    singular[:3, :3] = 0
    skew = proj.copy()
    skew[3] = (0.3, 0, -1, 0)
    for v, p, what in ((view[:3], proj, "view matrix"), (singular, proj, "singular"), (view, skew, "projection"),
                       (view, np.full((4, 4), np.inf), "projection")):
        with pytest.raises(SlimInputError, match=what):
            frame_geometry(v, p, np.zeros(3))
