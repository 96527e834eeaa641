"""Exact screen rectangles of spheres (core/screen_bounds.py)."""

import math

import numpy as np
import pytest

from slim_addon.core.render.camera import Camera
from slim_addon.core.render.screen_bounds import clip_planes, sphere_ndc_bounds, sphere_screen_rects


def sphere_points(center, radius, n=40000, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(center) + radius * v


def near_disk_points(center, radius, near, n=20000, seed=1):
    """The disk the near plane (z = -near) cuts from the ball (view space)."""
    cz = center[2]
    rho2 = radius ** 2 - (cz + near) ** 2
    if rho2 <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = math.sqrt(rho2) * np.sqrt(rng.uniform(0, 1, n))
    rad[: n // 2] = math.sqrt(rho2)  # half on the rim, where the extremes are
    return np.stack([center[0] + rad * np.cos(ang), center[1] + rad * np.sin(ang), np.full(n, -near)], 1)


def project(points, proj, perspective):
    h = np.c_[points, np.ones(len(points))] @ proj.T
    w = h[:, 3] if perspective else np.ones(len(points))
    return h[:, 0] / w, h[:, 1] / w


def visible_extent(center, radius, proj, perspective, near):
    pts = np.vstack([sphere_points(center, radius), near_disk_points(center, radius, near)])
    pts = pts[-pts[:, 2] >= near * (1 - 1e-12)]
    x, y = project(pts, proj, perspective)
    return x.min(), x.max(), y.min(), y.max()


def camera(projection="perspective", w=320, h=240, near=0.1, far=100.0):
    return Camera(projection, eye=(0, 0, 0), target=(0, 0, -1), up=(0, 1, 0), fov_y_deg=60,
                  ortho_height=4, near=near, far=far, width=w, height=h)


def random_spheres(rng, n):
    c = np.c_[rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), -rng.uniform(0.5, 8, n)]
    r = rng.uniform(0.05, 1.5, n)
    return c, r


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_bounds_contain_the_projected_sphere_and_are_tight(projection):
    cam = camera(projection, near=0.3)
    proj = cam.projection_matrix()
    persp = projection == "perspective"
    rng = np.random.default_rng(4)
    centers, radii = random_spheres(rng, 40)
    # force a few cases: crossing the near plane, containing the eye
    centers[0], radii[0] = (0.2, -0.1, -0.25), 0.4
    centers[1], radii[1] = (0.0, 0.0, 0.1), 0.5
    centers[2], radii[2] = (1.0, 0.5, -0.5), 0.45
    b = sphere_ndc_bounds(centers, radii, proj, persp)
    assert not b.culled.any()
    for i in range(len(radii)):
        xmin, xmax, ymin, ymax = visible_extent(centers[i], radii[i], proj, persp, cam.near)
        size = max(xmax - xmin, ymax - ymin)
        tol = 1e-12 * max(1.0, abs(b.x_min[i]), abs(b.x_max[i]), abs(b.y_min[i]), abs(b.y_max[i]))
        assert b.x_min[i] <= xmin + tol and b.x_max[i] >= xmax - tol
        assert b.y_min[i] <= ymin + tol and b.y_max[i] >= ymax - tol
        # tight: 40K random samples come within ~2e-4 of the exact extremes
        slack = max(xmin - b.x_min[i], b.x_max[i] - xmax, ymin - b.y_min[i], b.y_max[i] - ymax)
        assert slack <= 1e-3 * size, (i, slack, size)


def test_perspective_bound_is_wider_than_a_centre_quad():
    # a sphere off-axis, near the camera: the naive r / depth square under-covers
    cam = camera()
    proj = cam.projection_matrix()
    c, r = np.array([[2.0, 0.0, -2.5]]), np.array([1.0])
    b = sphere_ndc_bounds(c, r, proj, True)
    naive_hi = proj[0, 0] * (c[0, 0] + r[0]) / -c[0, 2]
    assert b.x_max[0] > naive_hi + 0.05
    _, xmax, _, _ = visible_extent(c[0], r[0], proj, True, cam.near)
    assert xmax > naive_hi


def test_culled_spheres():
    cam = camera(near=1.0, far=10.0)
    proj = cam.projection_matrix()
    c = np.array([[0, 0, 3.0], [0, 0, -0.3], [0, 0, -20.0], [0, 0, -5.0], [50, 0, -5]])
    r = np.array([1.0, 0.5, 2.0, 1.0, 1.0])
    for persp in (True, False):
        p = cam.projection_matrix() if persp else camera("orthographic", near=1.0, far=10.0).projection_matrix()
        rects = sphere_screen_rects(c, r, p, cam.width, cam.height, persp)
        assert list(rects.offscreen) == [True, True, True, False, True]
        assert rects.areas[0] == 0 and rects.areas[3] > 0


def test_camera_inside_a_sphere_covers_the_whole_screen():
    cam = camera()
    rects = sphere_screen_rects(np.array([[0.1, 0.2, -0.3]]), np.array([5.0]), cam.projection_matrix(),
                                cam.width, cam.height, True)
    assert (rects.x0[0], rects.y0[0], rects.x1[0], rects.y1[0]) == (0, 0, cam.width, cam.height)


def test_clip_planes_round_trip():
    for projection in ("perspective", "orthographic"):
        cam = camera(projection, near=0.37, far=123.0)
        n, f = clip_planes(cam.projection_matrix(), projection == "perspective")
        assert n == pytest.approx(0.37, rel=1e-12) and f == pytest.approx(123.0, rel=1e-12)


def test_off_centre_frustum():
    cam = camera()
    proj = cam.projection_matrix()
    proj[0, 2], proj[1, 2] = 0.3, -0.2  # shifted lens
    rng = np.random.default_rng(8)
    centers, radii = random_spheres(rng, 10)
    b = sphere_ndc_bounds(centers, radii, proj, True)
    for i in range(10):
        xmin, xmax, ymin, ymax = visible_extent(centers[i], radii[i], proj, True, cam.near)
        assert b.x_min[i] <= xmin + 1e-12 and b.x_max[i] >= xmax - 1e-12
        assert b.y_min[i] <= ymin + 1e-12 and b.y_max[i] >= ymax - 1e-12
        assert max(xmin - b.x_min[i], b.x_max[i] - xmax) <= 1e-3 * (xmax - xmin)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_pixel_rectangles_hold_exactly_the_pixels_whose_rays_hit(projection):
    """Every pixel whose centre ray meets the sphere at depth >= near is in
    the rectangle, and the rectangle is the bounding box of those pixels
    (up to one pixel where the bound passes between two pixel centres)."""
    cam = Camera(projection, eye=(0.3, -0.2, 4.0), target=(0, 0, 0), up=(0, 1, 0), fov_y_deg=50,
                 ortho_height=3.0, near=2.2, far=30, width=97, height=61)
    view = cam.view_matrix()
    rng = np.random.default_rng(11)
    centers = rng.uniform(-1.2, 1.2, (30, 3))
    radii = rng.uniform(0.05, 0.6, 30)
    centers[0], radii[0] = (0.0, 0.0, 2.0), 0.5  # crosses the near plane
    cv = centers @ view[:3, :3].T + view[:3, 3]
    rects = sphere_screen_rects(cv, radii, cam.projection_matrix(), cam.width, cam.height,
                                projection == "perspective")
    o, d = cam.pixel_rays()
    _, _, fwd = cam.basis()
    for i in range(30):
        rel = centers[i] - o
        tc = np.einsum("hwk,hwk->hw", rel, d)
        dist2 = np.einsum("hwk,hwk->hw", rel, rel) - tc ** 2
        half = np.sqrt(np.maximum(radii[i] ** 2 - dist2, 0))
        far_t = tc + half  # the far end of the chord must lie beyond near
        depth_far = np.einsum("hwk,k->hw", o - np.array(cam.eye), fwd) + far_t * (d @ fwd)
        hit = (dist2 < radii[i] ** 2) & (depth_far >= cam.near)
        rows, cols = np.nonzero(hit)
        if rows.size == 0:
            continue
        assert rects.y0[i] <= rows.min() and rows.max() < rects.y1[i]
        assert rects.x0[i] <= cols.min() and cols.max() < rects.x1[i]
        assert rects.y0[i] >= rows.min() - 1 and rects.y1[i] <= rows.max() + 2
        assert rects.x0[i] >= cols.min() - 1 and rects.x1[i] <= cols.max() + 2


def test_rect_areas_and_iteration():
    cam = camera()
    rects = sphere_screen_rects(np.array([[0, 0, -3.0]]), np.array([0.5]), cam.projection_matrix(),
                                cam.width, cam.height, True)
    x0, y0, x1, y1, off = rects
    assert not off[0] and rects.areas[0] == (x1[0] - x0[0]) * (y1[0] - y0[0]) > 0
    # centred sphere: symmetric rectangle
    assert x0[0] == cam.width - x1[0] and y0[0] == cam.height - y1[0]
