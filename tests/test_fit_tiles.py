"""core/fit/tiles.py: the tile plan, and tiled fits without seams (issue 17):
the error and the pinholes at the tile borders specifically, one root,
consistent orientation across tiles, georeferenced offsets."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.fit import FitOptions, metrics
from slim_addon.core.fit.tiles import SerialRunner, fit_tiled, plan_tiles, tile_members, tile_normals_task
from slim_addon.core.formats.scan_io import scan_from_arrays
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.raycast import render

AXES = np.array([1.0, 0.8, 0.6])  # an ellipsoid, so no tile sees a sphere's symmetry
TILE = 2000
TOL = 2e-3


def ellipsoid(n, seed=0, offset=(0.0, 0.0, 0.0)):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= AXES
    nrm = p / AXES**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return p + np.asarray(offset), nrm


def ray_ellipsoid(o, d):
    """Nearest hit distance of rays with the ellipsoid (inf on a miss), and
    how far inside the silhouette the ray passes (discriminant share)."""
    oo, dd = o / AXES, d / AXES
    a = np.einsum("ij,ij->i", dd, dd)
    b = 2 * np.einsum("ij,ij->i", oo, dd)
    c = np.einsum("ij,ij->i", oo, oo) - 1
    disc = b * b - 4 * a * c
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    return t, disc / (b * b + 1e-300)


@pytest.fixture(scope="module")
def tiled():
    p, n = ellipsoid(8000)
    model = fit_tiled(scan_from_arrays(p, n), FitOptions(tolerance=TOL), tile_points=TILE)
    return p, n, model


def test_the_plan_bounds_every_tile_and_owns_every_point():
    p, _ = ellipsoid(20000, seed=3)
    plan = plan_tiles(p, 3000)
    offsets, members, owner = tile_members(p, plan, 0.15)
    assert plan.count > 8 and np.all(owner >= 0)
    counts = np.bincount(owner, minlength=plan.count)
    assert counts.max() <= 3000 and counts.sum() == len(p)
    a, b = plan.boxes(0.0)
    inside = np.all((p >= a[owner]) & (p < b[owner]), axis=1)
    assert inside.all()  # a point's owner is the tile whose core cell holds it
    # Each tile's members: its own points and the band around it, nothing else.
    ga, gb = plan.boxes(0.15)
    for t in range(plan.count):
        ids = members[offsets[t]:offsets[t + 1]]
        want = np.flatnonzero(np.all((p >= ga[t]) & (p < gb[t]), axis=1))
        assert np.array_equal(np.sort(ids), want)
        assert set(np.flatnonzero(owner == t)) <= set(ids)


def test_a_small_scan_is_one_ordinary_fit():
    p, n = ellipsoid(1500)
    model = fit_tiled(scan_from_arrays(p, n), FitOptions(tolerance=TOL), tile_points=TILE)
    assert "tiles" not in model.metadata["fit"]


def test_tiles_merge_into_one_hierarchy(tiled):
    p, _, model = tiled
    fit = model.metadata["fit"]
    assert fit["tiles"]["count"] >= 8 and fit["tiles"]["fitted"] == fit["tiles"]["count"]
    assert not fit["tiles"]["failed"]
    assert np.sum(model.parents < 0) == 1  # one root
    assert model.validate().levels.max() >= 3
    assert fit["input_points"] == len(p) and fit["leaves_over_tolerance"] == 0
    # The merged model's own worst leaf and the tiles' outlier reports, as a single fit gives them.
    leaf = np.flatnonzero(model.is_leaf)
    assert fit["worst_leaf"]["error"] == pytest.approx(model.errors[leaf].max())
    assert fit["outliers"]["points"] == 0 and fit["outliers"]["where"] == []


def _planes(p):
    """Per axis, the coordinates of the tile faces inside the scan's box."""
    plan = plan_tiles(p, TILE)
    a, b = plan.boxes(0.0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return [np.unique([x for x in np.r_[a[:, k], b[:, k]] if lo[k] < x < hi[k]]) for k in range(3)]


def _axis_distance(p, planes):
    """(N, 3): distance to the nearest tile face across each axis."""
    return np.stack([np.min(np.abs(p[:, k, None] - planes[k][None, :]), axis=1) if len(planes[k])
                     else np.full(len(p), np.inf) for k in range(3)], axis=1)


def _border_distance(p):
    """Distance to the nearest tile border."""
    return np.min(_axis_distance(p, _planes(p)), axis=1)


def test_no_seam_error_at_tile_borders(tiled):
    p, n, model = tiled
    tol = model.metadata["fit"]["tolerance"]
    near = _border_distance(p) < 0.05
    assert near.sum() > 500
    d = metrics.surface_distances(model, p[near], n[near], tol)
    s = metrics.summarize(d)
    assert s["unmatched"] == 0
    assert s["p99"] <= 1.0 * tol and s["max"] <= 1.5 * tol


@pytest.mark.parametrize("borders", [1, 2, 3])  # across one border, where 4 tiles meet, where 8 do
def test_no_pinhole_step_or_second_sheet_in_a_view_across_the_borders(tiled, borders):
    p, n, model = tiled
    tol = model.metadata["fit"]["tolerance"]
    dist = np.sort(_axis_distance(p, _planes(p)), axis=1)
    # The scan point nearest to `borders` tile faces at once, seen along its normal.
    at = int(np.argmin(dist[:, borders - 1] + (dist[:, borders] < 0.1) * 10 if borders < 3 else dist[:, 2]))
    assert dist[at, borders - 1] < 0.05
    d = n[at]
    cam = Camera.framing(p[at], 0.2, 96, 96, projection="orthographic", direction=d,
                         up=(0.0, 1.0, 0.0) if abs(d[1]) < 0.9 else (0.0, 0.0, 1.0))
    buf = render(model, cam, dtype=np.float64)
    o, dirs = cam.pixel_rays()
    t, inner = ray_ellipsoid(o.reshape(-1, 3), dirs.reshape(-1, 3))
    truth = np.isfinite(t)
    mask = buf["mask"].reshape(-1)
    assert truth.sum() > 0.5 * truth.size  # the view is on the surface, across the borders
    solid = truth & (inner > 0.05)  # clear of the silhouette
    assert np.sum(solid & ~mask) == 0  # no pinhole
    assert np.sum(mask & ~truth) == 0  # no sheet beside the surface
    pos = buf["position"].reshape(-1, 3)[mask & truth]
    hit = o.reshape(-1, 3)[mask & truth] + dirs.reshape(-1, 3)[mask & truth] * t[mask & truth, None]
    # The first surface along each ray is the true one: no step, no second sheet in front.
    assert np.max(np.linalg.norm(pos - hit, axis=1)) <= 3.0 * tol


class FlippingRunner(SerialRunner):
    """Serial, but every other tile's estimated normals come back turned
    over, as a tile whose propagation seed faced the other way would."""

    def imap(self, fn, tasks):
        for i, res in super().imap(fn, tasks):
            if fn is tile_normals_task and i % 2:
                res["normals"] = -res["normals"]
            yield i, res


def test_clouds_without_normals_are_oriented_alike_across_tiles():
    p, n = ellipsoid(8000, seed=1)
    model = fit_tiled(scan_from_arrays(p, None), FitOptions(tolerance=TOL), tile_points=TILE, runner=FlippingRunner())
    assert model.metadata["fit"]["normals"] == "estimated" and not model.oriented
    from slim_addon.core.model.polynomial import gradient

    leaf = model.leaf_indices()
    c = model.centers[leaf]
    # Each leaf's gradient at its centre against the true outward normal there.
    g = gradient(model.coeffs[leaf], np.zeros((len(leaf), 3)))
    out = c / AXES**2
    agree = np.einsum("ij,ij->i", g, out) > 0
    assert agree.mean() > 0.99  # one sign over every tile, and outward like a single fit's
    tol = model.metadata["fit"]["tolerance"]
    s = metrics.summarize(metrics.surface_distances(model, p, n, tol))
    assert s["unmatched"] == 0 and s["p99"] <= tol


def test_georeferenced_offsets_fit_as_well_as_at_the_origin(tiled):
    p0, n, model0 = tiled
    offset = np.array([1.0e6, -2.0e6, 3.0e5])
    p, _ = ellipsoid(8000, offset=offset)
    model = fit_tiled(scan_from_arrays(p, n), FitOptions(tolerance=TOL), tile_points=TILE)
    tol = model.metadata["fit"]["tolerance"]
    assert tol == pytest.approx(model0.metadata["fit"]["tolerance"], rel=1e-9)
    assert abs(model.node_count - model0.node_count) <= 0.02 * model0.node_count
    s = metrics.summarize(metrics.surface_distances(model, p, n, tol))
    s0 = metrics.summarize(metrics.surface_distances(model0, p0, n, tol))
    assert s["unmatched"] == 0 and s["p99"] <= tol
    assert s["p99"] == pytest.approx(s0["p99"], rel=0.1, abs=0.05 * tol)


def test_a_mesh_is_tiled_with_its_triangles():
    trimesh = pytest.importorskip("trimesh")
    ball = trimesh.creation.icosphere(subdivisions=4)
    ball.vertices = ball.vertices * AXES
    scan = scan_from_arrays(ball.vertices, None, ball.faces)
    assert scan.is_mesh and scan.normals is not None
    model = fit_tiled(scan, FitOptions(tolerance=TOL), tile_points=800)
    fit = model.metadata["fit"]
    assert fit["tiles"]["count"] >= 4 and not fit["tiles"]["failed"] and model.oriented
    assert np.sum(model.parents < 0) == 1
    tol = fit["tolerance"]
    s = metrics.summarize(metrics.surface_distances(model, scan.points, scan.normals, tol))
    assert s["unmatched"] == 0 and s["p99"] <= tol
    # Drawn surface stays on the triangles (tiles cut the mesh: no flaps at the cuts).
    inv = metrics.invented_surface(model, scan.points, scan.faces, resolution=96,
                                   directions=metrics.VIEW_DIRECTIONS[:6])
    assert np.max(inv) <= 3 * tol
