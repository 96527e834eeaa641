"""The GPU passes (slim_addon/blender/gpu_renderer.py) in process, bpy 5.0.1:
against the float64 reference and analytic truth, the viewport API
(caches, node subsets, composite with depth) and bad input.

Image sizes stay small (llvmpipe on two shared cores); bench/render.py
measures speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from slim_addon.blender.gpu_backend import render_model_gpu  # noqa: E402
from slim_addon.core.render import raycast
from slim_verify import shapes  # noqa: E402
from slim_addon.core.render.camera import Camera  # noqa: E402
from slim_addon.core.errors import SlimInputError  # noqa: E402
from slim_addon.core.render.options import RenderOptions  # noqa: E402
from test_gpu_cases import (Case, buffer_metrics, cases, failures, framing, garbage, render_gpu,  # noqa: E402
                            sample, upload_version)


def _render(renderer, model, cam, options=None, node_ids=None, owner="test"):
    gm = renderer.model(owner, upload_version(model), model)
    stats = renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height, options,
                            node_ids=node_ids)
    return renderer.read_buffers(), stats


# ------------------------------------------------------------- reference
@pytest.mark.parametrize("case", cases(), ids=lambda c: c.name)
def test_matches_reference(renderer, case: Case):
    gpu = render_gpu(renderer, case, owner="ref")
    ref = raycast.render(case.model, case.camera, case.options)
    metrics = buffer_metrics(gpu, ref, case.model.diagonal())
    assert metrics["hits_ref"] > 50, "the case sees too little of its model to test anything"
    assert not failures(metrics, max_outliers=case.max_outliers), metrics
    # Shading is the same formula on both sides (float32 vs float64).
    assert metrics["color_max"] < 2e-3, metrics


def test_near_plane_case_really_cuts_the_surface(renderer):
    case = next(c for c in cases() if c.name == "near plane crossing perspective no culling")
    gpu = render_gpu(renderer, case, owner="near")
    hits = gpu["depth"][gpu["mask"]]
    # Seen from inside after the cut: hits exist both near the near plane and far behind it.
    assert hits.min() < case.camera.near + 0.2 and hits.max() > 2.0


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_clipping_region_cuts_along_each_ray(renderer, projection):
    """Alt+B: every drawn point lies inside the planes, the cut removes a
    real part of the torus, and without culling its inside shows through
    the cuts (hits that the unclipped view hides behind the front)."""
    from slim_addon.core.render import clip_region

    case = next(c for c in cases() if c.name == f"clipping region {projection} no culling")
    gpu = render_gpu(renderer, case, owner="clip")
    whole = render_gpu(renderer, Case("whole", case.model, Camera(**{**case.camera.__dict__, "clip_planes": None}),
                                      case.options), owner="clip")
    planes = case.camera.region_planes
    hit = gpu["mask"]
    inside = clip_region.contains(planes, gpu["position"][hit].astype(np.float64))
    slack = 1e-4 * case.model.diagonal()  # float32 positions on the cut itself
    near_cut = np.min(gpu["position"][hit].astype(np.float64) @ planes[:, :3].T + planes[:, 3], axis=1) > -slack
    assert near_cut.all() and inside.mean() > 0.9
    outside = ~clip_region.contains(planes, whole["position"][whole["mask"]].astype(np.float64))
    assert outside.mean() > 0.2, "the planes should cut a real part of the view away"
    behind = hit & whole["mask"] & (gpu["depth"] > whole["depth"] + 0.02 * case.model.diagonal())
    assert behind.sum() > 50, "the cut should open the torus onto its inside"


def test_far_plane_case_really_cuts_the_surface(renderer):
    case = next(c for c in cases() if c.name == "far plane crossing perspective no culling")
    gpu = render_gpu(renderer, case, owner="far")
    whole = render_gpu(renderer, Case("whole", case.model, Camera(**{**case.camera.__dict__, "far": 100.0}),
                                      case.options), owner="far")
    assert gpu["depth"][gpu["mask"]].max() <= case.camera.far * (1 + 1e-6)
    assert whole["depth"][whole["mask"]].max() > case.camera.far + 0.02 * case.model.diagonal()  # the cut removed surface


# ------------------------------------------------------- analytic truth
def _ray_sphere(cam: Camera, center, radius):
    o, d = cam.pixel_rays()
    oc = o - np.asarray(center, dtype=np.float64)
    b = np.einsum("ijk,ijk->ij", oc, d)
    disc = b * b - (np.einsum("ijk,ijk->ij", oc, oc) - radius * radius)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0.0))
    return hit, o + t[..., None] * d


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_sphere_depth_is_exact(renderer, projection):
    center, radius = np.array([0.3, -0.2, 0.1]), 0.8
    model = shapes.sphere(center=tuple(center), radius=radius, n_nodes=400, levels=2)
    cam = framing(model, 120, 100, projection)
    gpu, _ = _render(renderer, model, cam)
    hit, points = _ray_sphere(cam, center, radius)
    both = hit & gpu["mask"]
    assert both.sum() / (hit | gpu["mask"]).sum() > 0.995
    depth_err = np.abs(gpu["depth"][both] - cam.depth_of(points[both]))
    assert depth_err.max() < 1e-5
    normal = (points[both] - center) / radius
    assert np.degrees(np.arccos(np.clip(np.sum(gpu["normal"][both] * normal, axis=-1), -1, 1))).max() < 0.1


def test_non_uniform_object_scale_gives_the_exact_ellipsoid(renderer):
    """The viewport passes view @ matrix_world; a scaled unit sphere must
    render as the exact ellipsoid, with model-space positions on the sphere."""
    model = shapes.sphere(radius=1.0, n_nodes=400, levels=2)
    scale = np.diag([1.6, 0.7, 1.1, 1.0])
    cam = Camera(eye=(0.5, 0.8, 4.5), target=(0, 0, 0), fov_y_deg=40, near=0.5, far=10, width=112, height=96)
    gm = renderer.model("scaled", 0, model)
    renderer.render(gm, cam.view_matrix() @ scale, cam.projection_matrix(), cam.width, cam.height)
    gpu = renderer.read_buffers()
    # World-space truth: ray against the ellipsoid = ray in model space against the unit sphere.
    o, d = cam.pixel_rays()
    inv = np.diag(1.0 / np.diag(scale)[:3])
    om, dm = o @ inv, d @ inv
    a = np.einsum("ijk,ijk->ij", dm, dm)
    b = np.einsum("ijk,ijk->ij", om, dm)
    disc = b * b - a * (np.einsum("ijk,ijk->ij", om, om) - 1.0)
    hit = disc > 0
    t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / a
    both = hit & gpu["mask"]
    assert both.sum() / (hit | gpu["mask"]).sum() > 0.995
    world = o + t[..., None] * d
    assert np.abs(gpu["depth"][both] - cam.depth_of(world[both])).max() < 1e-5
    assert np.abs(np.linalg.norm(gpu["position"][both], axis=-1) - 1.0).max() < 1e-5
    assert np.abs(gpu["position"][both] - (om + t[..., None] * dm)[both]).max() < 1e-5


def test_far_from_the_origin_keeps_precision(renderer):
    """Node centres are stored relative to an anchor: a model 1e5 units from
    the origin renders as well as at the origin."""
    offset = np.array([1.0e5, -2.0e5, 3.0e5])
    model = sample("torus.slim").transformed(1.0, offset)
    cam = framing(model, 96, 96)
    gpu, _ = _render(renderer, model, cam)
    ref = raycast.render(model, cam)
    metrics = buffer_metrics(gpu, ref, model.diagonal())
    assert not failures(metrics), metrics
    assert np.abs(gpu["position"][gpu["mask"]] - ref["position"][gpu["mask"]]).max() < 0.05  # float32 of 3e5


# --------------------------------------------------------- viewport API
def test_model_uploads_once_per_version(renderer):
    model = sample("sphere.slim")
    calls = []

    def factory():
        calls.append(1)
        return model

    before = renderer.upload_count
    a = renderer.model("owner-x", 1, factory)
    b = renderer.model("owner-x", 1, factory)
    assert a is b and len(calls) == 1 and renderer.upload_count == before + 1
    c = renderer.model("owner-x", 2, factory)
    assert c is not a and len(calls) == 2 and renderer.upload_count == before + 2
    renderer.release("owner-x")
    assert renderer.model("owner-x", 2, factory) is not c


def test_node_subsets_change_only_the_index(renderer):
    model = sample("torus.slim")
    cam = framing(model, 96, 96)
    leaves = model.leaf_indices()
    half = leaves[::2]
    uploads = renderer.upload_count
    gpu_half, stats = _render(renderer, model, cam, node_ids=half, owner="subset")
    assert stats["drawn_nodes"] == len(half)
    gpu_all, stats = _render(renderer, model, cam, owner="subset")
    assert stats["drawn_nodes"] == len(leaves)
    assert renderer.upload_count == uploads + 1
    ref_half = raycast.render(model, cam, node_ids=half)
    assert not failures(buffer_metrics(gpu_half, ref_half, model.diagonal()))
    assert (gpu_half["mask"] != gpu_all["mask"]).any() or (gpu_half["weight"] != gpu_all["weight"]).any()
    empty, stats = _render(renderer, model, cam, node_ids=np.zeros(0, dtype=np.int64), owner="subset")
    assert stats["drawn_nodes"] == 0 and not empty["mask"].any() and not garbage(empty)


def test_targets_follow_the_size(renderer):
    model = sample("sphere.slim")
    for w, h in ((64, 48), (80, 80), (64, 48)):
        cam = framing(model, w, h)
        gpu, _ = _render(renderer, model, cam, owner="sizes")
        assert gpu["mask"].shape == (h, w) and gpu["color"].shape == (h, w, 4)
        assert not failures(buffer_metrics(gpu, raycast.render(model, cam), model.diagonal()))  # drawn at every size


def test_composite_writes_true_depth_both_ways(renderer):
    """Into a framebuffer holding a scene depth: SLIM pixels nearer than the
    scene replace it, farther ones stay hidden; the GPU state is restored."""
    import gpu

    model = sample("sphere.slim")
    cam = framing(model, 96, 96)
    buffers, _ = _render(renderer, model, cam, owner="composite")
    mvp = cam.projection_matrix() @ cam.view_matrix()
    hits = buffers["mask"]
    pos = np.concatenate([buffers["position"][hits].astype(np.float64), np.ones((hits.sum(), 1))], axis=1)
    clip = pos @ mvp.T
    window_depth = 0.5 * clip[:, 2] / clip[:, 3] + 0.5
    scene_depth = float(np.median(window_depth))  # a wall through the middle of the sphere

    color = gpu.types.GPUTexture((cam.width, cam.height), format="RGBA32F")
    depth = gpu.types.GPUTexture((cam.width, cam.height), format="DEPTH_COMPONENT32F")
    fb = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    state = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    gm = renderer.model("composite", upload_version(model), model)
    with fb.bind():
        fb.clear(color=(0.0, 0.0, 1.0, 1.0), depth=scene_depth)
        gpu.state.viewport_set(0, 0, cam.width, cam.height)
        # As in a draw handler: render (own framebuffers) while the target is bound, then composite.
        renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height)
        assert tuple(gpu.state.viewport_get()) == (0, 0, cam.width, cam.height)
        assert gpu.state.active_framebuffer_get() == fb
        renderer.composite_to_viewport()
        out = fb.read_color(0, 0, cam.width, cam.height, 4, 0, "FLOAT")
        zbuf = fb.read_depth(0, 0, cam.width, cam.height)
    assert (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get()) == state
    out.dimensions = cam.width * cam.height * 4
    img = np.array(out, dtype=np.float32).reshape(cam.height, cam.width, 4)[::-1]
    zbuf.dimensions = cam.width * cam.height
    z = np.array(zbuf, dtype=np.float32).reshape(cam.height, cam.width)[::-1]

    front = np.zeros_like(hits)
    front[hits] = window_depth < scene_depth - 1e-6
    back = np.zeros_like(hits)
    back[hits] = window_depth > scene_depth + 1e-6
    assert front.sum() > 100 and back.sum() > 100
    assert np.allclose(img[front], buffers["color"][front], atol=1e-6)
    assert np.allclose(z[front], window_depth[front[hits]], atol=1e-5)
    assert np.allclose(img[back], (0, 0, 1, 1)) and np.allclose(z[back], scene_depth)
    assert np.allclose(img[~hits], (0, 0, 1, 1))


def test_render_model_gpu_contract():
    model = sample("ellipsoid.slim")
    cam = framing(model, 80, 64)
    buffers, stats = render_model_gpu(model, cam, RenderOptions())
    assert set(buffers) == {"mask", "depth", "position", "normal", "color", "weight"}
    assert buffers["mask"].dtype == bool and buffers["depth"].dtype == np.float32
    for key in ("nodes", "drawn_nodes", "ms_total", "ms_per_pass"):
        assert key in stats
    assert set(stats["ms_per_pass"]) == {"pass1", "pass2", "pass3"}
    assert stats["nodes"] == model.node_count and stats["drawn_nodes"] == int(model.is_leaf.sum())
    assert all(math.isfinite(v) and v >= 0 for v in stats["ms_per_pass"].values())
    assert not failures(buffer_metrics(buffers, raycast.render(model, cam), model.diagonal()))


# ------------------------------------------------------------ bad input
def test_render_model_gpu_repeat_draws_viewport_frames():
    """repeat=N: the viewport's path (slot, screen rectangle, composite),
    the first frame drawn, the others from the frame cache, same buffers."""
    model = sample("ellipsoid.slim")
    cam = framing(model, 72, 56)
    once, _ = render_model_gpu(model, cam, RenderOptions())
    buffers, stats = render_model_gpu(model, cam, RenderOptions(), repeat=3)
    assert len(stats["ms_frames"]) == 3 and all(ms > 0 for ms in stats["ms_frames"])
    assert stats["cached_frames"] == 2 and not stats["cached"]
    for key in once:
        assert np.array_equal(buffers[key], once[key]), key
    for bad in (0, -1, 2.5, "3"):
        with pytest.raises(SlimInputError, match="repeat"):
            render_model_gpu(model, cam, RenderOptions(), repeat=bad)


def test_bad_input_is_a_clear_error(renderer):
    model = sample("sphere.slim")
    cam = framing(model, 32, 32)
    gm = renderer.model("bad", 0, model)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    with pytest.raises(SlimInputError, match="view matrix"):
        renderer.render(gm, view[:3], proj, 32, 32)
    with pytest.raises(SlimInputError, match="projection"):
        renderer.render(gm, view, np.eye(4) * np.nan, 32, 32)
    with pytest.raises(SlimInputError, match="size"):
        renderer.render(gm, view, proj, 0, 32)
    with pytest.raises(SlimInputError, match="node_ids"):
        renderer.render(gm, view, proj, 32, 32, node_ids=np.array([model.node_count]))
    with pytest.raises(SlimInputError, match="SlimModel"):
        renderer.model("bad2", 0, "not a model")


# ------------------------------------------------------ exact quad bounds
def _covered_rect(mask):
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    return cols.min(), rows.min(), cols.max() + 1, rows.max() + 1


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_quads_are_the_exact_screen_bounds(renderer, projection):
    """Each node's quad covers exactly the pixels of its support sphere's
    screen rectangle (core/screen_bounds.py), also off-axis, crossing the
    near plane and around the eye, when its zero set can lie anywhere in
    the support (here a centred sphere: no linear part to narrow it)."""
    from slim_addon.blender.gpu_targets import read_rgba as _read_rgba
    from slim_addon.core.model import SlimModel
    from slim_addon.core.render.screen_bounds import sphere_screen_rects

    rng = np.random.default_rng(7)
    cam = Camera(projection, eye=(0.0, 0.0, 3.0), target=(0.2, 0.1, 0.0), fov_y_deg=50, ortho_height=3.0,
                 near=1.0, far=8.0, width=90, height=70)
    centers = rng.uniform(-1.5, 1.5, (40, 3)) * (1.0, 1.0, 1.2)
    radii = rng.uniform(0.05, 0.6, 40)
    centers[0], radii[0] = (0.1, 0.0, 2.2), 0.5  # crosses the near plane
    centers[1], radii[1] = (0.0, 0.1, 2.9), 0.4  # holds the eye
    view = cam.view_matrix()
    cv = centers @ view[:3, :3].T + view[:3, 3]
    rects = sphere_screen_rects(cv, radii, cam.projection_matrix(), cam.width, cam.height, cam.is_perspective)
    exact = 0
    for i in range(len(radii)):
        coeffs = np.zeros((1, 20))
        coeffs[0, [0, 4, 5, 6]] = (-0.25, 1.0, 1.0, 1.0)  # a sphere: its zero set spans the support's bound
        node = SlimModel(centers[i:i + 1], radii[i:i + 1], [2], coeffs, oriented=False)
        gm = renderer.model("bounds", (projection, i), node)
        renderer.render(gm, view, cam.projection_matrix(), cam.width, cam.height, raster_only=True,
                        primitive="quad")
        covered = _covered_rect(_read_rgba(renderer._targets.fb_raster1, 0, cam.width, cam.height)[..., 0] > 0)
        if rects.offscreen[i]:
            assert covered is None, i
            continue
        want = (rects.x0[i], rects.y0[i], rects.x1[i], rects.y1[i])
        assert covered is not None, i
        # Never smaller; at most the 0.01-pixel safety margin's one pixel larger.
        never_smaller = all(c <= w for c, w in zip(covered[:2], want[:2])) and all(
            c >= w for c, w in zip(covered[2:], want[2:]))
        assert never_smaller, (i, covered, want)
        assert all(abs(c - w) <= 1 for c, w in zip(covered, want)), (i, covered, want)
        exact += covered == want
    assert exact >= 0.9 * np.count_nonzero(~rects.offscreen)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_quads_shrink_to_the_zero_sets_zone_and_lose_no_hit(renderer, projection):
    """A node whose zero set is a thin curved sheet gets a quad around the
    zone of its support where roots can lie: smaller than the support's
    rectangle when the sheet is seen obliquely, yet holding every pixel
    the float64 reference hits (single nodes of degree 1, 2 and 3)."""
    from slim_addon.blender.gpu_targets import read_rgba as _read_rgba
    from slim_addon.core.model import SlimModel

    rng = np.random.default_rng(11)
    cam = Camera(projection, eye=(0.3, -0.2, 3.0), target=(0.0, 0.0, 0.0), fov_y_deg=45, ortho_height=2.4,
                 near=0.5, far=8.0, width=96, height=80)
    smaller = 0
    for i in range(24):
        degree = 1 + i % 3
        coeffs = np.zeros((1, 20))
        normal = rng.normal(size=3)
        coeffs[0, 1:4] = normal / np.linalg.norm(normal)
        coeffs[0, 0] = rng.uniform(-0.3, 0.3)
        if degree >= 2:
            coeffs[0, 4:10] = rng.uniform(-0.12, 0.12, 6)
        if degree >= 3:
            coeffs[0, 10:20] = rng.uniform(-0.04, 0.04, 10)
        node = SlimModel(rng.uniform(-0.6, 0.6, (1, 3)), rng.uniform(0.3, 0.7, 1), [degree], coeffs, oriented=False)
        gm = renderer.model("zone", (projection, i), node)
        renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height, raster_only=True,
                        primitive="quad")
        quad = _read_rgba(renderer._targets.fb_raster1, 0, cam.width, cam.height)[..., 0] > 0
        hits = raycast.render(node, cam)["mask"]
        assert hits.any(), i
        assert not (hits & ~quad).any(), (i, np.count_nonzero(hits & ~quad))
        support = raycast.render(SlimModel(node.centers, node.radii, [2], _centred_sphere_coeffs(), oriented=False),
                                 cam)["mask"]
        smaller += np.count_nonzero(quad) < 0.8 * _rect_area(_covered_rect(support))
    assert smaller >= 6, smaller


def _centred_sphere_coeffs(radius: float = 0.999) -> np.ndarray:
    """|u|^2 - radius^2: a sphere just inside the support (its image is the support's disk)."""
    coeffs = np.zeros((1, 20))
    coeffs[0, [0, 4, 5, 6]] = (-radius * radius, 1.0, 1.0, 1.0)
    return coeffs


def _rect_area(rect) -> int:
    return 0 if rect is None else int((rect[2] - rect[0]) * (rect[3] - rect[1]))


def test_small_nodes_drawn_as_single_triangles_give_the_same_image(renderer):
    model = sample("torus.slim")
    cam = framing(model, 64, 48)
    gm = renderer.model("primitives", 0, model)
    out = {}
    for primitive in ("quad", "triangle", "auto"):
        stats = renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height,
                                primitive=primitive)
        out[primitive] = (renderer.read_buffers(), stats)
    assert out["quad"][1]["node_primitive"] == "quad" and out["triangle"][1]["node_primitive"] == "triangle"
    assert out["auto"][1]["node_primitive"] == ("triangle" if out["auto"][1]["median_node_px"] < 4 else "quad")
    quad, tri = out["quad"][0], out["triangle"][0]
    assert np.array_equal(quad["mask"], tri["mask"])
    # Same per-pixel work; only float32 interpolation across other triangles differs.
    np.testing.assert_allclose(tri["depth"][quad["mask"]], quad["depth"][quad["mask"]], rtol=3e-6)
    np.testing.assert_allclose(tri["weight"], quad["weight"], rtol=1e-4, atol=1e-6)
    assert not failures(buffer_metrics(tri, raycast.render(model, cam), model.diagonal()))
    with pytest.raises(SlimInputError, match="primitive"):
        renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), 8, 8, primitive="points")


def test_empty_and_invalid_models(renderer):
    from slim_addon.core.errors import SlimValidationError
    from slim_addon.core.model import SlimModel

    empty = SlimModel(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8), np.zeros((0, 20)))
    cam = Camera(width=24, height=16)
    buffers, stats = render_model_gpu(empty, cam)
    assert stats["drawn_nodes"] == 0 and not buffers["mask"].any() and not garbage(buffers)
    bad = sample("sphere.slim").copy()
    bad.centers[3, 1] = np.nan
    with pytest.raises(SlimValidationError, match="node 3"):
        renderer.model("nan", 0, bad)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_small_model_seen_from_far_away(renderer, projection):
    """A 0.1-unit model 500 units from the eye (Blender's orthographic
    viewports sit about clip_end / 2 back): rays start near the model, so
    float32 keeps its precision."""
    model = sample("torus.slim").transformed(0.1, np.zeros(3))
    lo, hi = model.bounds(leaves_only=True)
    center, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    direction = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    fov = math.degrees(2 * math.atan(1.1 * radius / 500.0))
    cam = Camera(projection, eye=tuple(center + 500.0 * direction), target=tuple(center), fov_y_deg=fov,
                 ortho_height=2.2 * radius, near=0.5, far=1000.0, width=96, height=96)
    gpu, _ = _render(renderer, model, cam, owner="far")
    metrics = buffer_metrics(gpu, raycast.render(model, cam), model.diagonal())
    assert metrics["hits_ref"] > 1000 and not failures(metrics), metrics


def test_raster_limit_runs_under_the_real_depth_state(renderer):
    """bench/render.py's raster limit: its pass 2 is depth-tested against the
    real pass 1 of the frame (a sphere hidden behind another adds no pass-2
    fragment where the front one is hit), and its pass 3 shades exactly the
    real frame's hit pixels."""
    from slim_addon.blender.gpu_targets import read_rgba as _read_rgba

    from test_gpu_cases import concatenate

    front = shapes.sphere(center=(0.0, 0.0, 0.0), radius=1.0, n_nodes=200, levels=1)
    back = shapes.sphere(center=(0.0, 0.0, -6.0), radius=1.6, n_nodes=200, levels=1)
    front, back = front.subset(front.is_leaf), back.subset(back.is_leaf)
    both = concatenate(front, back)
    cam = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), fov_y_deg=40, near=0.5, far=20.0, width=80, height=80)

    def raster(model, owner):
        gm = renderer.model(owner, upload_version(model), model)
        args = (gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height)
        renderer.render(*args)
        real = renderer.read_buffers()
        renderer.render(*args, raster_only=True)
        t = renderer._targets
        shaded = _read_rgba(t.fb_pass3, 0, t.width, t.height)[..., 3] > 0
        return real, _read_rgba(t.fb_pass2, 0, t.width, t.height)[..., 3].astype(np.float64), shaded

    real, frags_both, shaded = raster(both, "raster-both")
    assert np.array_equal(shaded, real["mask"])
    _, frags_front, _ = raster(front, "raster-front")
    _, frags_back, _ = raster(back, "raster-back")
    hidden = raycast.render(back, cam)["mask"] & real["mask"]
    assert hidden.sum() > 300 and frags_back[hidden].min() >= 1  # drawn on its own
    extra = frags_both[hidden].sum() - frags_front[hidden].sum()
    assert abs(extra) <= 0.01 * frags_back[hidden].sum(), (extra, frags_back[hidden].sum())
