"""core/fit/ on synthetic scans: local fits, the hierarchy, tolerances,
progress and cancellation, and hostile input (issue 8's fitting cases)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slim_addon.core import defaults
from slim_addon.core.errors import SlimCancelled, SlimInputError
from slim_addon.core.fit import FitOptions, fit_points, metrics
from slim_addon.core.fit.coverage import coverage_seeds, zero_set_rim_samples, zero_set_samples
from slim_addon.core.fit.local_fit import fit_nodes, normal_curvature_basis
from slim_addon.core.fit.triangle_index import TriangleIndex
from slim_addon.core.model.polynomial import MONOMIAL_DEGREE, evaluate, evaluate_jet, gradient

trimesh = pytest.importorskip("trimesh")


def sphere_points(n, seed=0, radius=1.0, centre=(0.0, 0.0, 0.0)):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return np.asarray(centre) + radius * p, p.copy()


def torus_points(n, seed=0, big=1.0, small=0.35):
    rng = np.random.default_rng(seed)
    t, f = rng.random(n) * 2 * np.pi, rng.random(n) * 2 * np.pi
    normal = np.c_[np.cos(t) * np.cos(f), np.sin(t) * np.cos(f), np.sin(f)]
    return big * np.c_[np.cos(t), np.sin(t), np.zeros(n)] + small * normal, normal


def rendered_stats(model, points, normals):
    tol = model.metadata["fit"]["tolerance"]
    s = metrics.summarize(metrics.surface_distances(model, points, normals, tol))
    return tol, s


# ------------------------------------------------------------- local fits
def _one_node(points, normals, centre, radius, max_degree=3, **kw):
    offsets = np.array([0, len(points)])
    return fit_nodes(points, normals, np.asarray([centre], float), np.array([radius]), offsets,
                     np.arange(len(points)), max_degree, **kw)


def test_a_quadric_patch_is_fitted_exactly_in_the_local_frame(monkeypatch):
    from slim_addon.core.fit import local_fit as fit_module

    p, n = sphere_points(400, seed=1, radius=2.0)
    patch = p[:, 2] > 1.6  # a cap
    c = np.array([0.0, 0.0, 1.8])
    # Without the ridge and the normal-curvature term a sphere is a quadric:
    # the solver recovers it exactly.
    monkeypatch.setattr(fit_module, "RIDGE", 0.0)
    exact = _one_node(p[patch], n[patch], c, 1.0, curvature_weight=0.0)
    monkeypatch.undo()
    assert exact.err_max[0, 0] > 1e-2  # a plane cannot follow the cap
    assert exact.err_max[0, 1] < 1e-9 and exact.err_max[0, 2] < 1e-9
    # The default trades a little of that for no second sheets: still close.
    fits = _one_node(p[patch], n[patch], c, 1.0)
    assert fits.err_max[0, 1] < 2e-2 and fits.err_max[0, 2] < 2e-2
    k = fits.coeffs[0, 1]
    u = (p[patch] - c) / 1.0
    grad = gradient(np.broadcast_to(k, (len(u), 20)), u)
    # |grad g| ~ 1 on the points, outward, and g < 0 inside the solid.
    length = np.linalg.norm(grad, axis=1)
    assert np.mean(length) == pytest.approx(1.0, rel=1e-9) and np.all(np.abs(length - 1) < 0.2)
    assert np.min(np.einsum("ij,ij->i", grad, n[patch]) / length) > 0.99
    inside = (np.array([0.0, 0.0, 1.2]) - c)[None]
    assert evaluate(k[None], inside)[0] < 0
    assert np.all(k[MONOMIAL_DEGREE > 2] == 0)


def test_coplanar_points_give_a_plane_not_exploding_coefficients():
    rng = np.random.default_rng(2)
    q = np.c_[rng.random((300, 2)) - 0.5, np.zeros(300)]
    n = np.tile([0.0, 0.0, 1.0], (300, 1))
    fits = _one_node(q, n, (0.0, 0.0, 0.0), 0.8)
    for d in range(3):
        assert fits.err_max[0, d] < 1e-9
        assert np.max(np.abs(fits.coeffs[0, d])) < 2.0  # O(1): no huge cancelling terms
    # The cubic's zero set inside the support is the plane and nothing else.
    u, ok = zero_set_samples(fits.coeffs[0, 2][None], np.random.default_rng(3).random((200, 3)) * 1.4 - 0.7)
    assert np.max(np.abs(u[ok][:, 2])) < 1e-6


def test_normal_curvature_rows_match_the_polynomial_kernels_hessian():
    # The fit's n^T Hess g n constraint rows, contracted with coefficients,
    # are the one kernel's Hessian (polynomial.evaluate_jet) along n.
    rng = np.random.default_rng(11)
    u, n, k = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)), rng.normal(size=(50, 20))
    hess = evaluate_jet(k, u, order=2).hessian
    expected = np.einsum("pi,pij,pj->p", n, hess, n)
    np.testing.assert_allclose(np.einsum("pk,pk->p", normal_curvature_basis(u, n), k), expected, rtol=1e-12, atol=1e-12)


def test_rim_samples_lie_on_the_zero_set_where_it_meets_the_sphere():
    # g = z - 0.3 + 0.2 x^3 (cubic): its rim at |u| = rho is a closed curve
    # around the z axis; every seed must land on it (g = 0 and |u| = rho),
    # spread all the way round.
    k = np.zeros((1, 20))
    k[0, 0], k[0, 3], k[0, 10] = -0.3, 1.0, 0.2
    rho = 0.9
    u, ok = zero_set_rim_samples(k, coverage_seeds(64, shell_only=True), rho=rho)
    assert ok.mean() > 0.95
    on = u[ok]
    np.testing.assert_allclose(np.linalg.norm(on, axis=1), rho, rtol=1e-12)
    g = evaluate(np.broadcast_to(k[0], (len(on), 20)), on)
    assert np.max(np.abs(g)) < 1e-6
    angle = np.sort(np.arctan2(on[:, 1], on[:, 0]))
    assert np.max(np.diff(np.r_[angle, angle[0] + 2 * np.pi])) < 0.5


def test_fit_options_default_to_the_shared_defaults():
    # One default, once: FitOptions reads core/defaults.py (issue 13).
    options = FitOptions()
    assert (options.tolerance, options.max_degree) == (defaults.FIT_TOLERANCE, defaults.FIT_MAX_DEGREE)


def test_normals_that_disagree_count_as_failures():
    p, n = sphere_points(300, seed=4)
    cap = p[:, 2] > 0.8
    bad = n[cap].copy()
    bad[:20] *= -1
    fits = _one_node(p[cap], bad, (0.0, 0.0, 0.9), 0.6)
    assert np.all(fits.flips[0] > 0)


# ---------------------------------------------------------------- models
def test_a_sphere_is_one_quadric():
    p, n = sphere_points(2500, seed=5)
    model = fit_points(p, n)
    assert model.node_count == 1 and model.degrees[0] == 2
    tol, s = rendered_stats(model, p, n)
    assert s["unmatched"] == 0 and s["max"] <= tol


@pytest.fixture(scope="module")
def torus_model():
    p, n = torus_points(4000, seed=5)
    return fit_points(p, n), p, n


def test_torus_fit_meets_the_tolerance_on_the_rendered_surface(torus_model):
    model, p, n = torus_model
    tol, s = rendered_stats(model, p, n)
    assert s["unmatched"] == 0
    assert s["p99"] <= tol and s["max"] <= 3 * tol
    assert tol == pytest.approx(1e-3 * np.linalg.norm(p.max(0) - p.min(0)))


def test_hierarchy_is_a_valid_lod_tree(torus_model):
    model, _, _ = torus_model
    model.validate()
    assert model.oriented
    leaf = model.is_leaf
    assert np.sum(model.parents == -1) == 1  # one root: the whole scan
    assert not leaf[0] and model.levels.max() >= 2
    # Children are about half their parents' size, and internal nodes keep fits.
    has_parent = model.parents >= 0
    assert np.median(model.radii[has_parent] / model.radii[model.parents[has_parent]]) < 0.7
    assert np.all(np.any(model.coeffs[~leaf, 1:] != 0, axis=1))
    assert np.all(model.errors[~leaf] > 0)
    # Leaves are within tolerance (distance along their points' normals).
    assert np.all(model.errors[leaf] <= model.metadata["fit"]["tolerance"] * (1 + 1e-9))
    json.dumps(model.metadata)  # the header must be able to hold it


def test_coarser_tolerance_gives_fewer_nodes_and_max_degree_is_respected():
    p, n = torus_points(3000, seed=6)
    fine = fit_points(p, n, tolerance=1e-3)
    coarse = fit_points(p, n, tolerance=1e-2)
    planes = fit_points(p, n, tolerance=1e-2, max_degree=1)
    assert coarse.node_count < fine.node_count
    assert set(np.unique(planes.degrees)) == {1}
    assert planes.node_count > coarse.node_count
    for model in (fine, coarse, planes):
        tol, s = rendered_stats(model, p, n)
        assert s["p99"] <= tol and s["max"] <= 3 * tol, (model.metadata["fit"], s)


def test_absolute_tolerance_is_in_model_units():
    p, n = sphere_points(1500, seed=7, radius=50.0)
    model = fit_points(p, n, tolerance=0.2, relative=False)
    assert model.metadata["fit"]["tolerance"] == 0.2
    tol, s = rendered_stats(model, p, n)
    assert s["p99"] <= 0.2 and s["max"] <= 0.6


def test_point_cloud_without_normals_fits_unoriented():
    p, n = torus_points(4000, seed=8)
    model = fit_points(p)
    assert not model.oriented and model.metadata["fit"]["normals"] == "estimated"
    tol, s = rendered_stats(model, p, n)
    assert s["p99"] <= tol and s["max"] <= 3 * tol


def test_open_patch_draws_no_surface_beyond_its_rim():
    ball = trimesh.creation.icosphere(subdivisions=4)
    keep = np.all(ball.vertices[ball.faces][:, :, 2] > 0.2, axis=1)
    cap = trimesh.Trimesh(ball.vertices, ball.faces[keep], process=False)
    cap.remove_unreferenced_vertices()
    model = fit_points(cap.vertices, None, cap.faces)
    tol = model.metadata["fit"]["tolerance"]
    drawn = metrics.invented_surface(model, cap.vertices, cap.faces, resolution=160)
    assert drawn.size > 5000
    assert np.max(drawn) <= 3 * tol  # the rim is not extrapolated
    s = metrics.summarize(metrics.surface_distances(model, cap.vertices, cap.vertex_normals, tol))
    assert s["unmatched"] == 0 and s["max"] <= 3 * tol


def test_leaves_at_an_open_rim_stay_on_the_data_under_dense_samples():
    # Over a hole a leaf draws alone; its whole zero set (2000 seeds, far
    # denser than the fitter's) must stay within 3 tol of the triangles.
    ball = trimesh.creation.icosphere(subdivisions=4)
    keep = np.all(ball.vertices[ball.faces][:, :, 2] > 0.2, axis=1)
    cap = trimesh.Trimesh(ball.vertices, ball.faces[keep], process=False)
    cap.remove_unreferenced_vertices()
    model = fit_points(cap.vertices, None, cap.faces)
    tol = model.metadata["fit"]["tolerance"]
    edges = np.sort(cap.edges, axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    rim = cap.vertices[np.unique(uniq[counts == 1])]
    assert len(rim) > 20
    leaves = np.flatnonzero(model.is_leaf)
    near = np.linalg.norm(model.centers[leaves, None] - rim[None], axis=2) < model.radii[leaves, None]
    ids = leaves[near.any(axis=1)]
    assert ids.size > 10
    u, ok = zero_set_samples(model.coeffs[ids], coverage_seeds(2000, 3))
    x = model.centers[ids, None] + model.radii[ids, None, None] * u
    d = TriangleIndex(cap.vertices, cap.faces).distance(x[ok], 10 * tol)
    assert ok.sum() > 1000 * ids.size and np.max(d) <= 3 * tol


# -------------------------------------------------------------- progress
def test_progress_is_monotonic_and_can_cancel():
    p, n = sphere_points(800, seed=9)
    seen = []
    fit_points(p, n, progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and all(isinstance(m, str) for _, m in seen)
    with pytest.raises(SlimCancelled):
        fit_points(p, n, progress=lambda f, m: f < 0.5)

    def stop(f, m):
        if f > 0.1:
            raise SlimCancelled("user stop")
    with pytest.raises(SlimCancelled, match="user stop"):
        fit_points(p, n, progress=stop)


# ---------------------------------------------------------- hostile input
@pytest.mark.parametrize("points,message", [
    (np.zeros((1, 3)), "at least 3"),
    (np.array([[0.0, 0, 0], [1, 0, 0]]), "at least 3"),
    (np.ones((50, 3)), "at least 3"),  # all duplicates of one point
    (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), "collinear"),
    (np.full((10, 3), np.nan), "no usable points"),
])
def test_degenerate_scans_are_clear_errors(points, message):
    with pytest.raises(SlimInputError, match=message):
        fit_points(points)


@pytest.mark.parametrize("kw,message", [
    ({"tolerance": 0.0}, "tolerance"), ({"tolerance": float("nan")}, "tolerance"),
    ({"tolerance": 0.7}, "relative tolerance"), ({"max_degree": 4}, "max degree"),
    ({"min_points": 1}, "min points"), ({"tolerance": 10.0, "relative": False}, "not smaller"),
])
def test_bad_options_are_clear_errors(kw, message):
    p, n = sphere_points(200, seed=10)
    with pytest.raises(SlimInputError, match=message):
        fit_points(p, n, **kw)


def test_flat_scan_gives_planes_on_the_data():
    g = np.stack(np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40)), -1).reshape(-1, 2)
    p = np.c_[g, 0.3 * g[:, 0] + 0.2 * g[:, 1]]
    model = fit_points(p)
    tol = model.metadata["fit"]["tolerance"]
    n = np.tile(np.array([-0.3, -0.2, 1.0]) / np.linalg.norm([-0.3, -0.2, 1.0]), (len(p), 1))
    s = metrics.summarize(metrics.surface_distances(model, p, n, tol))
    assert s["max"] <= 1e-6 * tol + 1e-12
    # Planes, except where a leaf at the border bends away to stay on the data.
    assert np.mean(model.degrees[model.is_leaf] == 1) > 0.8


def test_five_points_fit_without_nan():
    p, n = sphere_points(5, seed=11)
    model = fit_points(p, n)
    assert np.all(np.isfinite(model.coeffs)) and model.validate()
    s = metrics.summarize(metrics.surface_distances(model, p, n, model.metadata["fit"]["tolerance"]))
    assert s["unmatched"] == 0 and s["max"] <= model.metadata["fit"]["tolerance"]


def test_nan_rows_and_duplicates_are_dropped():
    p, n = sphere_points(1200, seed=12)
    dirty = np.r_[p, p[:300], np.full((7, 3), np.nan)]
    model = fit_points(dirty, np.r_[n, n[:300], np.ones((7, 3))])
    assert model.metadata["fit"]["dropped"] == {"non_finite": 7, "duplicates": 300}
    tol, s = rendered_stats(model, p, n)
    assert s["p99"] <= tol and s["max"] <= 3 * tol


def test_a_far_offset_costs_no_precision():
    p, n = sphere_points(1200, seed=13)
    near = fit_points(p, n)
    far = fit_points(p + 1e6, n)
    np.testing.assert_allclose(far.centers - 1e6, near.centers, atol=1e-6)
    tol, s = rendered_stats(far, p + 1e6, n)
    assert s["p99"] <= tol and s["max"] <= 3 * tol


def test_outliers_far_away_are_dropped():
    p, n = sphere_points(1500, seed=14)
    far = np.random.default_rng(15).normal(size=(12, 3))
    far *= 100 * 2 * np.sqrt(3) / np.linalg.norm(far, axis=1, keepdims=True)
    model = fit_points(np.r_[p, far], np.r_[n, far / np.linalg.norm(far, axis=1, keepdims=True)])
    assert model.metadata["fit"]["dropped"]["outliers"] == 12
    assert model.diagonal() < 2 * np.linalg.norm(p.max(0) - p.min(0))
    tol, s = rendered_stats(model, p, n)
    assert s["p99"] <= tol


@pytest.mark.parametrize("share", [1.0, 0.3])
def test_flipped_normals_are_repaired(share):
    p, n = sphere_points(1500, seed=16)
    flip = np.random.default_rng(17).random(len(p)) < share
    model = fit_points(p, np.where(flip[:, None], -n, n))
    tol = model.metadata["fit"]["tolerance"]
    # Outward again: rays from outside (culling on) find the surface.
    s = metrics.summarize(metrics.surface_distances(model, p, n, tol, both_sides=False))
    assert s["unmatched"] == 0 and s["p99"] <= tol and s["max"] <= 3 * tol


def test_noisy_scan_follows_the_noise_within_tolerance_or_reports_it():
    p, n = sphere_points(1500, seed=18)
    noisy = p + np.random.default_rng(19).normal(size=p.shape) * 0.1 * np.sqrt(4 * np.pi / 1500)
    model = fit_points(noisy, n)
    tol, s = rendered_stats(model, noisy, n)
    assert s["unmatched"] == 0 and s["p99"] <= tol and s["max"] <= 3 * tol
