"""The float64 reference ray caster (core/raycast.py) against analytic truth."""

import numpy as np
import pytest

from slim_addon.core.defaults import BASE_COLOR
from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimInputError
from slim_addon.core.model import SlimModel
from slim_addon.core.render.raycast import (
    _tiles,
    candidate_rects,
    drawn_node_ids,
    render,
    render_with_stats,
    trace_pairs,
)
from slim_addon.core.render.options import RenderOptions
from slim_addon.core.render.shading import FILL_LIGHT, KEY_LIGHT, shade

F64 = np.float64


# ------------------------------------------------------------ analytic SLIMs
def quadric_coeffs(A, b, k, centers, radii):
    """The global quadric f(x) = x.A.x + b.x + k in each node's frame
    x = c + r u, divided by r^2 (so the coefficients stay O(1))."""
    centers = np.atleast_2d(np.asarray(centers, F64))
    radii = np.asarray(radii, F64).reshape(-1)
    out = np.zeros((len(centers), 20))
    out[:, 0] = (np.einsum("ni,ij,nj->n", centers, A, centers) + centers @ b + k) / radii ** 2
    out[:, 1:4] = (2 * centers @ A + b) / radii[:, None]
    out[:, 4], out[:, 5], out[:, 6] = A[0, 0], A[1, 1], A[2, 2]
    out[:, 7], out[:, 8], out[:, 9] = 2 * A[0, 1], 2 * A[1, 2], 2 * A[0, 2]
    return out


def ellipsoid_quadric(center, axes):
    A = np.diag(1.0 / np.asarray(axes, F64) ** 2)
    c = np.asarray(center, F64)
    return A, -2 * A @ c, c @ A @ c - 1.0


def one_node_model(A, b, k, node_center, node_radius, oriented=True):
    return SlimModel(np.atleast_2d(node_center), [node_radius], [2],
                     quadric_coeffs(A, b, k, node_center, [node_radius]), oriented=oriented)


def covered_model(A, b, k, surface_points, radius, signs=None, oriented=True):
    """Many nodes on the surface, each carrying the same global quadric."""
    n = len(surface_points)
    coeffs = quadric_coeffs(A, b, k, surface_points, np.full(n, radius))
    if signs is not None:
        coeffs *= np.asarray(signs, F64)[:, None]
    return SlimModel(surface_points, np.full(n, radius), np.full(n, 2), coeffs, oriented=oriented)


def fibonacci(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    rho = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], 1)


def exact_quadric_hits(A, b, k, cam, cull=True):
    """Nearest root t with depth in [near, far] of every pixel ray, solved
    directly in model coordinates; with cull only entering roots count."""
    o, d = cam.pixel_rays()
    a2 = np.einsum("hwi,ij,hwj->hw", d, A, d)
    a1 = 2 * np.einsum("hwi,ij,hwj->hw", o, A, d) + d @ b
    a0 = np.einsum("hwi,ij,hwj->hw", o, A, o) + o @ b + k
    disc = a1 * a1 - 4 * a2 * a0
    sq = np.sqrt(np.maximum(disc, 0))
    qq = -0.5 * (a1 + np.where(a1 >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        roots = np.stack([qq / a2, a0 / qq], -1)
    roots[disc < 0] = np.nan
    _, _, fwd = cam.basis()
    d0 = (o - np.array(cam.eye)) @ fwd
    dfwd = d @ fwd
    depth = d0[..., None] + roots * dfwd[..., None]
    ok = (depth >= cam.near) & (depth <= cam.far)
    if cull:  # entering: d/dt f = 2 a2 t + a1 <= 0
        ok &= (2 * a2[..., None] * roots + a1[..., None]) <= 0
    t = np.where(ok, roots, np.inf).min(-1)
    hit = np.isfinite(t)
    return hit, np.where(hit, d0 + t * dfwd, np.inf), o + np.where(hit, t, 0)[..., None] * d, disc, roots


def analytic_normals(A, b, points):
    g = 2 * points @ A + b
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def persp_camera(**kw):
    base = dict(eye=(0.6, 0.9, 4.0), target=(0.05, -0.02, 0.0), up=(0, 1, 0), fov_y_deg=35,
                near=0.5, far=20.0, width=120, height=96)
    base.update(kw)
    return Camera("perspective", **base)


def ortho_camera(**kw):
    base = dict(eye=(0.6, 0.9, 4.0), target=(0.05, -0.02, 0.0), up=(0, 1, 0), ortho_height=2.6,
                near=0.5, far=20.0, width=120, height=96)
    base.update(kw)
    return Camera("orthographic", **base)


def assert_matches_exact(buf, hit, depth, points, normals, disc, rel=1e-9, interior=None, min_pixels=500):
    """mask equal away from grazing rays, depth/normal to float64 precision."""
    graze = np.abs(disc) < 1e-9 * np.abs(disc).max()
    assert np.all((buf["mask"] == hit) | graze)
    both = buf["mask"] & hit if interior is None else buf["mask"] & hit & interior
    assert both.sum() > min_pixels
    assert np.all(np.abs(buf["depth"][both] - depth[both]) <= rel * np.abs(depth[both]))
    scale = np.abs(points[both]).max()
    assert np.all(np.abs(buf["position"][both] - points[both]) <= rel * 10 * scale)
    cosang = np.einsum("ij,ij->i", buf["normal"][both], normals[both])
    assert np.all(cosang >= 1 - 1e-12)
    miss = ~buf["mask"]
    assert np.all(np.isinf(buf["depth"][miss])) and np.all(buf["normal"][miss] == 0)
    assert np.all(buf["color"][miss] == 0)
    for key in ("position", "normal", "color", "weight"):
        assert np.all(np.isfinite(buf[key]))


# ------------------------------------------------------ analytic comparisons
@pytest.mark.parametrize("make_camera", [persp_camera, ortho_camera])
def test_one_node_sphere_matches_ray_sphere_to_1e9(make_camera):
    A, b, k = ellipsoid_quadric((0.1, -0.05, 0.02), (1.0, 1.0, 1.0))
    model = one_node_model(A, b, k, (0.0, 0.0, 0.0), 1.5)
    cam = make_camera()
    buf = render(model, cam, dtype=F64)
    hit, depth, pts, disc, _ = exact_quadric_hits(A, b, k, cam)
    assert_matches_exact(buf, hit, depth, pts, analytic_normals(A, b, pts), disc)


@pytest.mark.parametrize("make_camera", [persp_camera, ortho_camera])
def test_multi_node_ellipsoid_reproduces_the_quadric(make_camera):
    axes = np.array([1.0, 0.7, 0.5])
    center = np.array([0.05, 0.0, -0.03])
    A, b, k = ellipsoid_quadric(center, axes)
    surface = center + fibonacci(400) * axes
    model = covered_model(A, b, k, surface, 0.3)
    cam = make_camera()
    buf, stats = render_with_stats(model, cam, dtype=F64)
    hit, depth, pts, disc, _ = exact_quadric_hits(A, b, k, cam)
    assert_matches_exact(buf, hit, depth, pts, analytic_normals(A, b, pts), disc)
    assert stats["drawn_nodes"] == 400 and stats["blended_pairs"] > 2 * stats["hit_pixels"]


def test_weight_is_one_minus_rho_squared_squared():
    A, b, k = ellipsoid_quadric((0.1, -0.05, 0.02), (1.0, 1.0, 1.0))
    centre, radius = np.array([0.2, 0.1, 0.3]), 1.6
    buf = render(one_node_model(A, b, k, centre, radius), persp_camera(width=48, height=40), dtype=F64)
    m = buf["mask"]
    rho2 = np.sum((buf["position"][m] - centre) ** 2, axis=1) / radius ** 2
    np.testing.assert_allclose(buf["weight"][m], (1 - rho2) ** 2, rtol=1e-12)


def tilted_plane_node(center, radius, normal, point):
    """A degree-1 node whose zero set is the plane through `point` with
    unit `normal`: g(u) = n . (c + r u - point) / r."""
    n = np.asarray(normal, F64) / np.linalg.norm(normal)
    k = np.zeros(20)
    k[0] = n @ (np.asarray(center, F64) - point) / radius
    k[1:4] = n
    return k


def test_pass2_blends_the_kappa_neighbourhood_with_the_documented_weights():
    # node 0: the plane z = 0; node 1: a tilted plane 0.3 r behind it at the
    # ray (inside KAPPA r = 0.5 r); node 2: a plane 0.6 r behind (outside).
    r = 1.0
    n1 = np.array([0.2, 0.0, 1.0]) / np.linalg.norm([0.2, 0.0, 1.0])
    coeffs = np.stack([tilted_plane_node((0, 0, 0), r, (0, 0, 1), np.zeros(3)),
                       tilted_plane_node((0, 0, 0), r, n1, np.array([0.1, 0.0, -0.3])),
                       tilted_plane_node((0, 0, 0), r, (0, 0, 1), np.array([0.0, 0.0, -0.6]))])
    model = SlimModel(np.zeros((3, 3)), np.full(3, r), np.ones(3), coeffs)
    o, d = np.array([[0.1, 0.2, 5.0]]), np.array([[0.0, 0.0, -1.0]])
    hits = sphere_trace(model, o, d, cull=True)
    # the roots, by hand: node 0 at z = 0, node 1 where n1 . (x - p1) = 0
    z1 = -0.3  # the ray passes x = 0.1, the x of p1
    t0, t1 = 5.0, 5.0 - z1
    w0 = (1 - (0.1 ** 2 + 0.2 ** 2)) ** 2
    w1 = (1 - (0.1 ** 2 + 0.2 ** 2 + z1 ** 2)) ** 2
    assert hits.t_hat[0] == t0
    assert hits.t[0] == pytest.approx((w0 * t0 + w1 * t1) / (w0 + w1), rel=1e-15)
    assert hits.weight[0] == pytest.approx(w0 + w1, rel=1e-15)
    blend = w0 * np.array([0, 0, 1.0]) + w1 * n1
    np.testing.assert_allclose(hits.normal[0], blend / np.linalg.norm(blend), atol=1e-15)
    # without node 1, node 2 (0.6 r behind) is outside the neighbourhood
    alone = sphere_trace(model, o, d, node_ids=[0, 2], cull=True)
    assert alone.t[0] == t0 and alone.weight[0] == pytest.approx(w0, rel=1e-15)


def test_float32_buffers_follow_the_contract():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    buf = render(one_node_model(A, b, k, (0, 0, 0), 1.2), persp_camera(width=40, height=30))
    shapes = {"mask": (30, 40), "depth": (30, 40), "position": (30, 40, 3), "normal": (30, 40, 3),
              "color": (30, 40, 4), "weight": (30, 40)}
    for key, shape in shapes.items():
        assert buf[key].shape == shape
        assert buf[key].dtype == (bool if key == "mask" else np.float32)
    assert np.all(buf["color"][buf["mask"], 3] == 1) and np.all(buf["weight"][buf["mask"]] > 0)


# ------------------------------------------------------------------ planes
def plane_models(normal, offset, radius=0.8, centres=None):
    """n.x = offset as degree-1 nodes and as degree-2 nodes with a zero
    quadratic part."""
    normal = np.asarray(normal, F64) / np.linalg.norm(normal)
    if centres is None:
        u = np.cross(normal, [0.3, 0.5, 0.8])
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        g = np.linspace(-1, 1, 5)
        centres = np.array([offset * normal + a * u + c * v for a in g for c in g])
    n = len(centres)
    coeffs = np.zeros((n, 20))
    coeffs[:, 0] = (centres @ normal - offset) / radius
    coeffs[:, 1:4] = normal
    lin = SlimModel(centres, np.full(n, radius), np.full(n, 1), coeffs)
    quad = SlimModel(centres, np.full(n, radius), np.full(n, 2), coeffs)
    return lin, quad


@pytest.mark.parametrize("degree_index", [0, 1])
def test_planes_match_ray_plane_depth(degree_index):
    normal, offset = np.array([0.2, 0.3, 1.0]), 0.1
    model = plane_models(normal, offset)[degree_index]
    cam = persp_camera(width=80, height=64)
    buf = render(model, cam, dtype=F64)
    o, d = cam.pixel_rays()
    nn = normal / np.linalg.norm(normal)
    t = (offset - o @ nn) / (d @ nn)
    pts = o + t[..., None] * d
    m = buf["mask"]
    assert m.sum() > 1000
    np.testing.assert_allclose(buf["position"][m], pts[m], rtol=0, atol=1e-12)
    np.testing.assert_allclose(buf["normal"][m], np.broadcast_to(nn, pts.shape)[m], atol=1e-14)


def test_rays_parallel_to_a_plane_miss_without_nan():
    lin, quad = plane_models([0.0, 1.0, 0.0], 0.0)
    # orthographic rays along -z: exactly parallel to the plane y = 0
    cam = ortho_camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), width=64, height=63)
    for model in (lin, quad):
        buf = render(model, cam, dtype=F64)
        # the middle row's rays lie in the plane (p == 0): no root, like the rest
        assert not buf["mask"].any()
        for key in ("position", "normal", "color", "weight"):
            assert np.all(np.isfinite(buf[key]))


def test_nearly_planar_quadric_matches_exact_depth():
    # f = z - 0.1 + 1e-8 (x^2 + y^2): quadratic part 1e-8 of the linear part
    A = np.diag([1e-8, 1e-8, 0.0])
    b, k = np.array([0.0, 0.0, 1.0]), -0.1
    model = covered_model(A, b, k, np.c_[fibonacci(200)[:, :2] * 1.2, np.full(200, 0.1)], 0.4)
    cam = persp_camera(width=80, height=64)
    buf = render(model, cam, dtype=F64)
    hit, depth, pts, disc, _ = exact_quadric_hits(A, b, k, cam)
    both = buf["mask"] & hit
    assert both.sum() > 1000
    assert np.all(np.abs(buf["depth"][both] - depth[both]) <= 1e-12 * depth[both])


# ------------------------------------------------------- special rays
def sphere_trace(model, origins, dirs, node_ids=None, cull=True, t_min=0.0, t_max=np.inf):
    n = len(origins)
    nodes = np.arange(model.node_count) if node_ids is None else np.asarray(node_ids)
    pr = np.repeat(np.arange(n), len(nodes))
    pn = np.tile(nodes, n)
    return trace_pairs(model, origins, dirs, t_min, t_max, pr, pn, cull)


def test_tangent_ray_hits_at_the_tangent_point():
    A, b, k = ellipsoid_quadric((0, 0, 0), (0.5, 0.5, 0.5))
    model = one_node_model(A, b, k, (0, 0, 0), 1.0)
    o = np.array([[-3.0, 0.5, 0.0], [-3.0, 0.5 + 1e-9, 0.0], [-3.0, 0.5 - 1e-9, 0.0]])
    d = np.tile([1.0, 0, 0], (3, 1))
    hits = sphere_trace(model, o, d)
    assert list(hits.hit) == [True, False, True]
    np.testing.assert_allclose(hits.position[0], [0, 0.5, 0], atol=1e-15)
    np.testing.assert_allclose(hits.normal[0], [0, 1, 0], atol=1e-15)
    assert hits.position[2][0] == pytest.approx(-np.sqrt(0.25 - (0.5 - 1e-9) ** 2), rel=1e-6)


def three_sheet_model():
    """One cubic node: g = (x + 0.5) x (x - 0.5) * 4, three parallel planes."""
    k = np.zeros((1, 20))
    k[0, 10] = 4.0    # x^3
    k[0, 1] = -1.0    # -0.25 * 4 x
    return SlimModel(np.zeros((1, 3)), [1.0], [3], k)


def test_cubic_node_with_three_roots_blends_the_nearest_entering_sheet():
    model = three_sheet_model()
    o = np.array([[-5.0, 0.1, 0.05], [5.0, -0.2, 0.1]])
    d = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    # culling off: the first sheet met
    free = sphere_trace(model, o, d, cull=False)
    np.testing.assert_allclose(free.position[:, 0], [-0.5, 0.5], atol=1e-15)
    # culling on: g increases along +x at x = -0.5 (leaving) ... entering sheets only
    cull = sphere_trace(model, o, d, cull=True)
    # along +x: p' = 12 x^2 - 1 < 0 only at x = 0 ; along -x at x = +-0.5
    np.testing.assert_allclose(cull.position[:, 0], [0.0, 0.5], atol=1e-15)
    assert np.all(np.abs(np.abs(cull.normal[:, 0]) - 1) < 1e-15)


def test_backface_culling_on_and_off_with_an_inside_out_sphere():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = one_node_model(-A, -b, -k, (0, 0, 0), 1.3)  # negative outside: inverted
    cam = persp_camera(width=64, height=48)
    culled = render(model, cam, dtype=F64)
    plain = render(model, cam, RenderOptions(backface_culling=False), dtype=F64)
    hit, depth_front, _, disc, roots = exact_quadric_hits(A, b, k, cam, cull=False)
    o, d = cam.pixel_rays()
    _, _, fwd = cam.basis()
    depth_back = np.fmax(roots[..., 0], roots[..., 1]) * (d @ fwd)
    inner = hit & (np.abs(disc) > 1e-6 * np.abs(disc).max())
    assert inner.sum() > 300
    assert np.all(culled["mask"][inner]) and np.all(plain["mask"][inner])
    np.testing.assert_allclose(culled["depth"][inner], depth_back[inner], rtol=1e-9)
    np.testing.assert_allclose(plain["depth"][inner], depth_front[inner], rtol=1e-9)


def test_unoriented_model_normals_face_the_viewer():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    surface = fibonacci(300)
    signs = np.where(np.random.default_rng(0).random(300) < 0.5, -1.0, 1.0)
    model = covered_model(A, b, k, surface, 0.35, signs=signs, oriented=False)
    cam = persp_camera(width=96, height=80)
    buf = render(model, cam, dtype=F64)
    hit, depth, pts, disc, roots = exact_quadric_hits(A, b, k, cam, cull=False)
    o, d = cam.pixel_rays()
    # away from the silhouette (where far-side roots could join the blend)
    chord = np.abs(roots[..., 0] - roots[..., 1])
    interior = np.nan_to_num(chord) > 0.8
    assert_matches_exact(buf, hit, depth, pts, analytic_normals(A, b, pts), disc, interior=interior)
    m = buf["mask"]
    assert np.all(np.einsum("ij,ij->i", buf["normal"][m], d[m]) <= 1e-12)
    # the same signs in an "oriented" model cancel each other's normals
    bad = render(SlimModel(model.centers, model.radii, model.degrees, model.coeffs, oriented=True), cam,
                 RenderOptions(backface_culling=False), dtype=F64)
    both = bad["mask"] & interior
    cosang = np.einsum("ij,ij->i", bad["normal"][both], analytic_normals(A, b, pts)[both])
    assert np.mean(cosang < 0.99) > 0.2


def rim_plane_model():
    """Plane z = 1 in a unit node at the origin: it touches the support
    sphere at one point, where the weight (1 - rho^2)^2 is exactly 0."""
    k = np.zeros((1, 20))
    k[0, 0], k[0, 3] = -1.0, 1.0
    return SlimModel(np.zeros((1, 3)), [1.0], [1], k)


def test_zero_weight_sum_is_a_miss_without_nan():
    model = rim_plane_model()
    o, d = np.array([[0.0, 0.0, -3.0], [0.5, 0.0, -3.0]]), np.array([[0.0, 0.0, 1.0]] * 2)
    hits = sphere_trace(model, o, d, cull=False)
    # ray 0 passes the node centre and meets the plane on the rim: t_hat = 4
    assert hits.t_hat[0] == 4.0 and not hits.hit[0] and hits.weight[0] == 0
    assert np.all(hits.position[0] == 0) and np.all(hits.normal[0] == 0) and np.isinf(hits.t[0])
    assert np.isinf(hits.t_hat[1]) and not hits.hit[1]  # meets the plane outside the support
    assert not np.isnan(hits.position).any() and not np.isnan(hits.normal).any()


def test_zero_weight_pixel_renders_as_a_miss():
    # 3x3 orthographic image whose centre ray is the rim ray above
    cam = ortho_camera(eye=(0.0, 0.0, -3.0), target=(0.0, 0.0, 0.0), ortho_height=0.3, near=0.1,
                       width=3, height=3)
    buf = render(rim_plane_model(), cam, RenderOptions(backface_culling=False), dtype=F64)
    assert not buf["mask"].any() and np.isinf(buf["depth"]).all()
    for key in ("position", "normal", "color", "weight"):
        assert np.all(buf[key] == 0)


def test_camera_inside_a_support_sphere():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = one_node_model(A, b, k, (0, 0, 0), 10.0)  # the eye is inside the support
    cam = persp_camera(eye=(0.3, 0.2, 3.0), target=(0, 0, 0), fov_y_deg=60, width=64, height=48)
    buf, stats = render_with_stats(model, cam, dtype=F64)
    assert stats["pairs"] == 64 * 48  # a conservative whole-screen rectangle
    hit, depth, pts, disc, _ = exact_quadric_hits(A, b, k, cam)
    assert_matches_exact(buf, hit, depth, pts, analytic_normals(A, b, pts), disc)


def test_surface_crossing_the_near_plane():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = covered_model(A, b, k, fibonacci(300), 0.35)
    cam = persp_camera(eye=(0.0, 0.0, 2.5), target=(0, 0, 0), near=1.9, fov_y_deg=50, width=80, height=80)
    for cull in (True, False):
        buf = render(model, cam, RenderOptions(backface_culling=cull), dtype=F64)
        hit, depth, pts, disc, roots = exact_quadric_hits(A, b, k, cam, cull=cull)
        assert np.all(buf["depth"][buf["mask"]] >= cam.near)
        # without culling, far-side roots join the blend near the silhouette
        interior = None if cull else np.nan_to_num(np.abs(roots[..., 0] - roots[..., 1])) > 0.8
        assert_matches_exact(buf, hit, depth, pts, analytic_normals(A, b, pts), disc, min_pixels=200,
                             interior=interior)
        clipped = ~hit & (disc > 0)  # front root before near, back root culled
        assert clipped.sum() > 100 if cull else clipped.sum() == 0


# ----------------------------------------------------------------- cost
def test_pairs_equal_the_sum_of_rectangle_areas_not_nodes_times_pixels():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 0.8, 0.6))
    model = covered_model(A, b, k, fibonacci(2000) * [1, 0.8, 0.6], 0.1)
    cam = persp_camera(width=100, height=80)
    _, stats = render_with_stats(model, cam)
    rects = candidate_rects(model, cam, drawn_node_ids(model))
    assert stats["pairs"] == int(rects.areas.sum())
    assert stats["pairs"] < 0.02 * 2000 * 100 * 80
    assert stats["support_pairs"] <= stats["pairs"] and stats["hit_pairs"] <= stats["support_pairs"]


def test_rectangle_candidates_equal_brute_force_over_all_pairs():
    """Rendering with screen-rectangle candidates gives exactly what every
    (pixel, node) pair gives: no rectangle drops a contributing pair."""
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 0.8, 0.6))
    model = covered_model(A, b, k, fibonacci(150) * [1, 0.8, 0.6], 0.35)
    for cam in (persp_camera(width=40, height=32, near=3.3), ortho_camera(width=40, height=32)):
        buf = render(model, cam, RenderOptions(backface_culling=False), dtype=F64)
        o, d = cam.pixel_rays()
        o, d = o.reshape(-1, 3), d.reshape(-1, 3)
        _, _, fwd = cam.basis()
        d0, df = (o - np.array(cam.eye)) @ fwd, d @ fwd
        n = len(o)
        pr = np.repeat(np.arange(n), model.node_count)
        pn = np.tile(np.arange(model.node_count), n)
        hits = trace_pairs(model, o, d, (cam.near - d0) / df, (cam.far - d0) / df, pr, pn, False, camera=cam)
        assert np.array_equal(hits.hit, buf["mask"].ravel())
        np.testing.assert_allclose(hits.depth[hits.hit], buf["depth"].ravel()[hits.hit], rtol=1e-14)
        np.testing.assert_allclose(hits.normal, buf["normal"].reshape(-1, 3), atol=1e-14)
        np.testing.assert_allclose(hits.weight, buf["weight"].ravel(), rtol=1e-12)


def test_small_chunks_give_the_same_image():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 0.8, 0.6))
    model = covered_model(A, b, k, fibonacci(300) * [1, 0.8, 0.6], 0.3)
    cam = persp_camera(width=50, height=40)
    big, s1 = render_with_stats(model, cam, dtype=F64)
    small, s2 = render_with_stats(model, cam, chunk_pairs=500, dtype=F64)
    tiny, s3 = render_with_stats(model, cam, chunk_pairs=150, dtype=F64)  # rows split into pieces
    assert s1["pairs"] == s2["pairs"] == s3["pairs"]
    for key in big:
        np.testing.assert_array_equal(big[key], small[key])
        np.testing.assert_array_equal(big[key], tiny[key])


def test_tiles_cover_every_pixel_with_pairs_once():
    rng = np.random.default_rng(0)
    width = 37
    row_pairs = rng.integers(0, 400, 50)
    row_pairs[[3, 4, 20]] = 0
    covered = np.zeros((50, width), int)
    for r0, r1, c0, c1 in _tiles(row_pairs, 150, width):
        assert r1 > r0 and c1 > c0
        covered[r0:r1, c0:c1] += 1
        if r1 - r0 > 1:
            assert row_pairs[r0:r1].sum() <= 150
        if c1 - c0 < width:  # a split row: about 150 pairs per piece
            assert row_pairs[r0] > 150 and row_pairs[r0] * (c1 - c0) / width <= 2 * 150
    np.testing.assert_array_equal(covered, (row_pairs > 0)[:, None] * np.ones((1, width), int))


# ------------------------------------------------------------ trace_pairs
def test_trace_pairs_sorts_dedupes_and_validates():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = covered_model(A, b, k, fibonacci(60), 0.6)
    rng = np.random.default_rng(3)
    o = rng.normal(size=(50, 3)) * 0.2 + [0, 0, 4]
    d = -o + rng.normal(size=(50, 3)) * 0.1
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pr = np.repeat(np.arange(50), 60)
    pn = np.tile(np.arange(60), 50)
    ref = trace_pairs(model, o, d, 0.0, np.inf, pr, pn, True, chunk_pairs=97)
    perm = rng.permutation(len(pr))
    shuffled = trace_pairs(model, o, d, 0.0, np.inf, np.r_[pr[perm], pr[:500]], np.r_[pn[perm], pn[:500]], True)
    assert ref.hit.sum() > 40
    for field in ("hit", "t_hat", "t", "position", "normal", "weight"):
        np.testing.assert_array_equal(getattr(ref, field), getattr(shuffled, field))
    # positions lie on the sphere, normals are its normals
    np.testing.assert_allclose(np.linalg.norm(ref.position[ref.hit], axis=1), 1, atol=1e-14)
    np.testing.assert_allclose(ref.normal[ref.hit], ref.position[ref.hit], atol=1e-13)
    with pytest.raises(SlimInputError, match="pair_node"):
        trace_pairs(model, o, d, 0.0, np.inf, [0], [60], True)
    with pytest.raises(SlimInputError, match="unit"):
        trace_pairs(model, o, d * 2, 0.0, np.inf, [0], [0], True)
    with pytest.raises(SlimInputError, match="differ in length"):
        trace_pairs(model, o, d, 0.0, np.inf, [0, 1], [0], True)
    with pytest.raises(SlimInputError, match="t_min"):
        trace_pairs(model, o, d, np.zeros(3), np.inf, [0], [0], True)


def test_node_ids_choose_the_drawn_nodes():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = covered_model(A, b, k, fibonacci(200), 0.4)
    cam = persp_camera(width=48, height=40)
    right_half = np.flatnonzero(model.centers[:, 0] > 0.2)
    part, stats = render_with_stats(model, cam, node_ids=right_half)
    assert stats["drawn_nodes"] <= len(right_half) < 150
    full = render(model, cam)
    assert 0 < part["mask"].sum() < 0.8 * full["mask"].sum()
    assert np.all(full["mask"][part["mask"]])
    as_mask = render(model, cam, node_ids=model.centers[:, 0] > 0.2)
    np.testing.assert_array_equal(as_mask["depth"], part["depth"])
    with pytest.raises(SlimInputError):
        render(model, cam, node_ids=[500])
    # a parent hides from the default drawn set (leaves only)
    parents = np.full(201, 0)
    parents[0] = -1
    tree = SlimModel(np.r_[[[0, 0, 0]], model.centers], np.r_[3.0, model.radii], np.r_[2, model.degrees],
                     np.r_[quadric_coeffs(A, b, k, [[0, 0, 0]], [3.0]), model.coeffs], parents)
    assert 0 not in drawn_node_ids(tree)


def test_empty_model_renders_an_empty_image():
    model = SlimModel(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8), np.zeros((0, 20)))
    buf, stats = render_with_stats(model, persp_camera(width=8, height=6))
    assert not buf["mask"].any() and stats["pairs"] == 0 and np.isinf(buf["depth"]).all()


# ----------------------------------------------------------------- shading
def test_studio_shading_formula():
    cam = persp_camera()
    right, up, fwd = cam.basis()
    n_cam = np.array([0.3, 0.4, np.sqrt(1 - 0.25)])
    n = n_cam[0] * right + n_cam[1] * up - n_cam[2] * fwd
    dvec = fwd.copy()  # the central ray: v = (0, 0, 1) in camera space
    rgb = shade(n[None], dvec[None], (right, up, fwd))[0]
    v = np.array([0.0, 0.0, 1.0])
    h = (KEY_LIGHT + v) / np.linalg.norm(KEY_LIGHT + v)
    diffuse = 0.75 * max(n_cam @ KEY_LIGHT, 0) + 0.30 * max(n_cam @ FILL_LIGHT, 0)
    spec = 0.25 * max(n_cam @ h, 0) ** 40
    want = np.clip(np.array(BASE_COLOR) * (0.15 + diffuse) + spec, 0, 1)
    np.testing.assert_allclose(rgb, want, atol=1e-14)
    # two-sided: the flipped normal shades the same
    np.testing.assert_allclose(shade(-n[None], dvec[None], (right, up, fwd))[0], want, atol=1e-14)
    np.testing.assert_allclose(shade(n[None], dvec[None], (right, up, fwd), "normal")[0], 0.5 + 0.5 * n)
    with pytest.raises(SlimInputError):
        shade(n[None], dvec[None], (right, up, fwd), "matte")


def test_rendered_colours_use_the_shading_of_the_normals():
    A, b, k = ellipsoid_quadric((0, 0, 0), (1, 1, 1))
    model = one_node_model(A, b, k, (0, 0, 0), 1.2)
    cam = persp_camera(width=40, height=32)
    buf = render(model, cam, RenderOptions(shading="normal"), dtype=F64)
    m = buf["mask"]
    np.testing.assert_allclose(buf["color"][m, :3], 0.5 + 0.5 * buf["normal"][m], atol=1e-15)
    studio = render(model, cam, dtype=F64)
    _, d = cam.pixel_rays()
    np.testing.assert_allclose(studio["color"][m, :3], shade(studio["normal"][m], d[m], cam.basis()), atol=1e-15)
