"""Node-level occlusion culling against a depth buffer (core/render/occlusion.py).

The test's own definition of a visible node is per pixel and exact: a node
may show at a pixel whose ray crosses its support where the scene's window
depth is at least that of the ray's entry into the support, less KAPPA
support radii (the nearest the composite can put anything of the node
there). The culling must keep every node that definition finds visible,
on random scenes, in both projections, under non-uniform scale."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.render import occlusion
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.occlusion import DepthPyramid, view_depth, visible_model_nodes, window_depth
from slim_addon.core.render.options import KAPPA

W, H = 64, 48


def camera(projection: str) -> Camera:
    return Camera(projection, (0.3, 0.2, 6.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0, 4.0, near=0.5, far=20.0,
                  width=W, height=H)


def random_scene(cam: Camera, rng, blocks: int = 12) -> np.ndarray:
    """(H, W) window depths: rectangles at random view depths over 'nothing' (1.0)."""
    depth = np.ones((H, W), dtype=np.float32)
    proj = cam.projection_matrix()
    for _ in range(blocks):
        x0, y0 = rng.integers(0, W - 4), rng.integers(0, H - 4)
        x1, y1 = x0 + rng.integers(2, W // 2), y0 + rng.integers(2, H // 2)
        d = rng.uniform(1.0, 11.0)
        depth[y0:y1, x0:x1] = np.minimum(depth[y0:y1, x0:x1], window_depth(d, proj, cam.is_perspective))
    return depth


def brute_force_visible(cam: Camera, depth: np.ndarray, centers, radii, model: np.ndarray) -> np.ndarray:
    """Per pixel: the ray (world space) into the model's space, the entry
    into each support sphere, its depth less KAPPA radii along the view
    depth, its window depth against the scene's."""
    o, d = cam.pixel_rays()
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    inv = np.linalg.inv(model)
    om, dm = o @ inv[:3, :3].T + inv[:3, 3], d @ inv[:3, :3].T
    view = cam.view_matrix() @ model
    extent = np.linalg.norm(view[2, :3])
    proj, scene = cam.projection_matrix(), depth.reshape(-1).astype(np.float64)
    out = np.zeros(len(centers), dtype=bool)
    brute_force_visible.on_screen = np.zeros(len(centers), dtype=bool)
    for k, (c, r) in enumerate(zip(centers, radii)):
        oc = om - c
        a, b, cc = (dm * dm).sum(1), (oc * dm).sum(1), (oc * oc).sum(1) - r * r
        disc = b * b - a * cc
        hit = disc >= 0
        t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / a
        t_exit = (-b + np.sqrt(np.where(hit, disc, 0.0))) / a
        entry = om + np.maximum(t, 0.0)[:, None] * dm
        entry_depth = -(entry @ view[2, :3] + view[2, 3])
        hit &= t_exit > 0
        brute_force_visible.on_screen[k] = hit.any()
        nearest = entry_depth - KAPPA * r * extent
        if np.any(hit & (nearest <= cam.near)):
            out[k] = True
            continue
        node_window = window_depth(np.maximum(nearest, cam.near), proj, cam.is_perspective)
        out[k] = np.any(hit & (scene >= node_window))
    return out


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("scaled", [False, True])
def test_never_culls_a_node_with_a_visible_pixel(projection, scaled):
    rng = np.random.default_rng(7 + scaled + 2 * (projection == "orthographic"))
    cam = camera(projection)
    model = np.eye(4)
    if scaled:
        model[:3, :3] = np.diag([1.6, 0.7, 1.2]) @ _rotation(rng)
        model[:3, 3] = (0.2, -0.1, 0.3)
    culled = hidden = 0
    for _ in range(6):
        depth = random_scene(cam, rng)
        n = 150
        centers = rng.uniform([-2.5, -2.0, -6.0], [2.5, 2.0, 4.5], size=(n, 3))
        radii = rng.uniform(0.02, 0.6, n)
        nodes = occlusion.model_nodes(centers, radii, cam.view_matrix() @ model, cam.projection_matrix(), W, H,
                                      cam.is_perspective)
        mask = occlusion.visible(DepthPyramid(depth), nodes)
        x0, y0, x1, y1, offscreen = nodes.rects()
        inner = ~nodes.keep & ~offscreen  # the rectangle of all the nodes holds each one's
        assert np.all((x0[inner] >= nodes.rect[0]) & (y0[inner] >= nodes.rect[1])
                      & (x1[inner] <= nodes.rect[2]) & (y1[inner] <= nodes.rect[3]))
        truth = brute_force_visible(cam, depth, centers, radii, model)
        assert not np.any(truth & ~mask), "a node with a visible pixel was culled"
        shown = brute_force_visible.on_screen  # (nodes off screen are the frustum cull's)
        culled += int((~mask & shown).sum())
        hidden += int((~truth & shown).sum())
    assert culled > 0.2 * hidden  # not passed by culling nothing (the other tests check tightness)


def _rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q


def test_pyramid_bound_is_never_below_the_true_maximum_and_tight_on_tiles():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.0, 1.0, size=(37, 53)).astype(np.float32)
    pyramid = DepthPyramid(depth, origin=(5, 9))
    n = 2000
    x0, y0 = rng.integers(5, 5 + 53, n), rng.integers(9, 9 + 37, n)
    x1 = np.minimum(x0 + rng.integers(1, 40, n), 5 + 53)
    y1 = np.minimum(y0 + rng.integers(1, 30, n), 9 + 37)
    bound = pyramid.max_depth(x0, y0, x1, y1)
    exact = np.array([depth[b - 9:d - 9, a - 5:c - 5].max() for a, b, c, d in zip(x0, y0, x1, y1)])
    assert np.all(bound >= exact)
    # One-pixel rectangles read level 0: exact.
    single = pyramid.max_depth(x0, y0, x0 + 1, y0 + 1)
    assert np.array_equal(single, depth[y0 - 9, x0 - 5].astype(np.float64))
    # Outside the pyramid's area, or empty: unknown, +inf.
    assert np.all(np.isinf(pyramid.max_depth([0, 10, 10], [10, 0, 10], [7, 12, 10], [12, 12, 12])))


def test_a_node_reaching_the_near_plane_is_never_culled():
    cam = camera("perspective")
    depth = np.zeros((H, W), dtype=np.float32)  # the scene at the near plane everywhere
    view = cam.view_matrix()
    eye = np.array(cam.eye)
    # Centres just beyond near, radii that cross it, and one entirely behind the scene.
    forward = -view[2, :3]
    centers = np.array([eye + forward * 0.6, eye + forward * 0.55 + view[0, :3] * 0.1, eye + forward * 5.0])
    radii = np.array([0.3, 0.2, 0.5])
    mask = visible_model_nodes(DepthPyramid(depth), centers, radii, view, cam.projection_matrix(), W, H, True)
    assert mask.tolist() == [True, True, False]


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_fully_and_partly_hidden(projection):
    """A wall at view depth 3 covering the left half of the region: nodes
    at depth 8 behind its left part are culled; behind its edge or to the
    right, kept; in front of it, kept."""
    cam = camera(projection)
    proj, view = cam.projection_matrix(), cam.view_matrix()
    wall = np.ones((H, W), dtype=np.float32)
    wall[:, : W // 2] = window_depth(3.0, proj, cam.is_perspective)
    world = np.linalg.inv(view)

    def at(ndc_x, depth):  # a view-space point on the horizontal midline, back to world
        if cam.is_perspective:
            x = ndc_x * depth / proj[0, 0]
        else:
            x = (ndc_x - proj[0, 3]) / proj[0, 0]
        return (world @ np.array([x, 0.0, -depth, 1.0]))[:3]

    centers = np.array([at(-0.6, 8.0), at(-0.2, 8.0), at(0.0, 8.0), at(0.5, 8.0), at(-0.6, 2.0)])
    radii = np.full(5, 0.1)
    mask = visible_model_nodes(DepthPyramid(wall), centers, radii, view, proj, W, H, cam.is_perspective)
    assert mask.tolist() == [False, False, True, True, True]
    # Everything behind a full wall goes; nothing goes when the wall is far.
    full = np.full((H, W), window_depth(3.0, proj, cam.is_perspective), dtype=np.float32)
    assert not visible_model_nodes(DepthPyramid(full), centers[:4], radii[:4], view, proj, W, H,
                                   cam.is_perspective).any()
    far = np.full((H, W), window_depth(9.0, proj, cam.is_perspective), dtype=np.float32)
    assert visible_model_nodes(DepthPyramid(far), centers, radii, view, proj, W, H, cam.is_perspective).all()


def test_a_node_just_behind_the_scene_surface_is_kept_within_the_slack():
    """The slacks: a node whose nearest contribution lies within them of the
    scene's surface is kept, one clearly behind is culled."""
    cam = camera("perspective")
    proj, view = cam.projection_matrix(), cam.view_matrix()
    world = np.linalg.inv(view)
    r = 0.05
    reach = (1.0 + KAPPA) * r
    scene = 4.0
    depth = np.full((H, W), window_depth(scene, proj, True), dtype=np.float32)
    offsets = [0.0, 0.5 * occlusion.VIEW_DEPTH_SLACK * scene, 1e-2]
    centers = np.array([(world @ np.array([0.0, 0.0, -(scene + reach + e), 1.0]))[:3] for e in offsets])
    mask = visible_model_nodes(DepthPyramid(depth), centers, np.full(3, r), view, proj, W, H, True)
    assert mask.tolist() == [True, True, False]


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_window_and_view_depth_are_inverse_and_match_blender(projection):
    cam = camera(projection)
    proj = cam.projection_matrix()
    d = np.linspace(cam.near, cam.far, 50)
    z = window_depth(d, proj, cam.is_perspective)
    assert z[0] == pytest.approx(0.0, abs=1e-12) and z[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(z) > 0)
    clip = proj @ np.c_[np.zeros((50, 2)), -d, np.ones(50)].T  # 0.5 z/w + 0.5, docs/BACKENDS.md
    assert np.allclose(z, 0.5 * clip[2] / clip[3] + 0.5)
    assert np.allclose(view_depth(z, proj, cam.is_perspective), d)


def test_bad_projection_and_depth_are_refused():
    with pytest.raises(ValueError):
        DepthPyramid(np.zeros((0, 4)))
    proj = camera("perspective").projection_matrix()
    proj[2, 0] = 0.1  # depth would depend on x
    with pytest.raises(ValueError):
        window_depth(1.0, proj, True)


@pytest.mark.parametrize("scene", ["random", "near wall", "far wall", "near half"])
def test_the_shortcuts_agree_with_the_exact_rectangles(scene):
    """visible() decides from the depth's extremes over the rectangle of all
    the nodes where they settle every node (all behind its farthest depth,
    or all nearer than its nearest); the answer keeps every node the exact
    maximum over its own rectangle keeps, and that rectangle holds every
    node's own."""
    rng = np.random.default_rng(11)
    cam = camera("perspective")
    proj = cam.projection_matrix()
    near_wall = window_depth(1.5, proj, True)
    depth = {"random": random_scene(cam, rng),
             "near wall": np.full((H, W), near_wall, dtype=np.float32),
             "far wall": np.full((H, W), window_depth(12.0, proj, True), dtype=np.float32),
             "near half": np.where(np.arange(W) < W // 2, near_wall, 1.0)[None].repeat(H, 0).astype(np.float32)}[scene]
    centers = rng.uniform([-1.0, -1.0, -3.0], [1.0, 1.0, 1.0], size=(200, 3))
    nodes = occlusion.model_nodes(centers, np.full(200, 0.1), cam.view_matrix(), proj, W, H, True)
    x0, y0, x1, y1, offscreen = nodes.rects()
    exact = np.array([depth[b:d, a:c].max() if c > a and d > b else np.inf for a, b, c, d in zip(x0, y0, x1, y1)])
    needed = nodes.keep | ~(nodes.window > exact)
    mask = occlusion.visible(DepthPyramid(depth), nodes)
    assert not np.any(needed & ~mask)
    expected = {"random": 0 < mask.sum() < 200, "near wall": mask.sum() == nodes.keep.sum() < 200,
                "far wall": mask.all(), "near half": nodes.keep.sum() < mask.sum() < 200}
    assert expected[scene]
    rx0, ry0, rx1, ry1 = nodes.rect
    test = ~nodes.keep & ~offscreen
    assert np.all((x0[test] >= rx0) & (y0[test] >= ry0) & (x1[test] <= rx1) & (y1[test] <= ry1))


@pytest.mark.parametrize("shape", [(1, 37), (37, 1), (5, 3), (64, 64), (33, 65)])
def test_pyramid_of_odd_shapes(shape):
    """Every rectangle of small and odd-sized buffers: the bound is never
    below the true maximum and never above the whole buffer's; its levels
    end at one texel holding the maximum."""
    rng = np.random.default_rng(sum(shape))
    h, w = shape
    depth = rng.uniform(0.0, 1.0, size=shape).astype(np.float32)
    pyramid = DepthPyramid(depth)
    assert pyramid.levels[-1].shape == (1, 1) and pyramid.levels[-1][0, 0] == depth.max()
    boxes = np.array([(x0, y0, x1, y1) for x0 in range(w) for x1 in range(x0 + 1, w + 1)
                      for y0 in range(h) for y1 in range(y0 + 1, h + 1)])
    boxes = boxes[rng.permutation(len(boxes))[:3000]]
    bound = pyramid.max_depth(*boxes.T)
    exact = np.array([depth[b:d, a:c].max() for a, b, c, d in boxes])
    assert np.all(bound >= exact) and np.all(bound <= depth.max())
    lo, hi = pyramid.extremes(0, 0, w, h)
    assert (lo, hi) == (float(depth.min()), float(depth.max()))


def test_depths_that_are_not_finite_hide_nothing():
    cam = camera("orthographic")
    proj, view = cam.projection_matrix(), cam.view_matrix()
    depth = np.full((H, W), window_depth(3.0, proj, False), dtype=np.float32)
    centers = np.array([(np.linalg.inv(view) @ np.array([0.0, 0.0, -8.0, 1.0]))[:3]])
    assert not visible_model_nodes(DepthPyramid(depth), centers, [0.2], view, proj, W, H, False).any()
    depth[H // 2, W // 2] = np.nan  # a pixel of unknown depth inside the node's rectangle
    assert visible_model_nodes(DepthPyramid(depth), centers, [0.2], view, proj, W, H, False).all()
