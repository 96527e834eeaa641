"""The fitter's faster paths give the answers of the plain computations
they replace (issue 17, "faster on ordinary scans too"):

* local_fit: the gradient rows' Gram and right-hand side from the value
  rows' (DERIVATIVE), the Cholesky fast path of the truncated solve, and a
  whole bucket fit against the straightforward stacked design matrix;
* coverage: samples gathered over batches and seed sets and measured at
  once give the radii that measuring node by node gives; a mesh's nearest
  own vertex by |p|^2 - 2 x.p is the nearest by distance;
* spatial: spheres_holding finds SphereIndex.point_pairs' pairs, and
  _Grid.neighbourhood the 27 cells a direct lookup finds."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.fit import coverage, local_fit, spatial, sphere_index
from slim_addon.core.fit.constants import CURVATURE_WEIGHT, NORMAL_WEIGHT, RIDGE, TRUNCATION
from slim_addon.core.fit.options import FitOptions, Progress
from slim_addon.core.fit.preparation import prepare
from slim_addon.core.formats.scan_io import scan_from_arrays
from slim_addon.core.model.polynomial import MONOMIAL_DEGREE, N_COEFFS, monomial_basis, monomial_gradient_basis

trimesh = pytest.importorskip("trimesh")


def test_gradient_rows_gram_and_rhs_follow_from_the_value_rows():
    rng = np.random.default_rng(1)
    u, n = rng.normal(size=(6, 40, 3)), rng.normal(size=(6, 40, 3))
    bv = monomial_basis(u)
    bg = monomial_gradient_basis(u).reshape(6, 120, 20)
    want_gram = np.matmul(bg.transpose(0, 2, 1), bg)
    want_rhs = np.matmul(bg.transpose(0, 2, 1), n.reshape(6, 120, 1))[..., 0]
    got_gram = local_fit.gradient_gram(np.matmul(bv.transpose(0, 2, 1), bv))
    got_rhs = local_fit.gradient_rhs(np.matmul(bv.transpose(0, 2, 1), n))
    np.testing.assert_allclose(got_gram, want_gram, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got_rhs, want_rhs, rtol=1e-12, atol=1e-9)
    # The gradient of a fit's coefficients is the value basis times DERIVATIVE @ k.
    k = rng.normal(size=20)
    np.testing.assert_allclose(np.einsum("bmaj,j->bma", monomial_gradient_basis(u), k),
                               np.stack([bv @ (local_fit.DERIVATIVE[a] @ k) for a in range(3)], axis=-1),
                               rtol=1e-12, atol=1e-12)


def _normal_matrices(rng, count, k):
    """Symmetric PSD (count, k, k): most well conditioned, some rank
    deficient (with a consistent right-hand side), some zero."""
    a = rng.normal(size=(count, k, 3 * k))
    a[: count // 5, :, : k // 2] = 0.0
    g = a @ a.transpose(0, 2, 1)
    g[count // 5: count // 4] = 0.0
    rhs = np.einsum("bij,bj->bi", g, rng.normal(size=(count, k))) + (np.arange(count) >= count // 4)[:, None] * \
        rng.normal(size=(count, k))
    return g, rhs


@pytest.mark.parametrize("k", [4, 10, 20])
def test_truncated_solve_is_the_eigen_solve_with_its_cholesky_fast_path(k):
    rng = np.random.default_rng(k)
    g, rhs = _normal_matrices(rng, 400, k)
    want = local_fit._eigen_solve(g, rhs)
    got = local_fit._truncated_solve(g, rhs)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    # Only well-conditioned batches: every matrix takes the fast path.
    good = slice(400 // 4, None)
    np.testing.assert_allclose(local_fit._truncated_solve(g[good], rhs[good]), want[good], rtol=1e-9,
                               atol=1e-9 * np.abs(want).max())


def test_positive_definite_is_what_cholesky_accepts():
    rng = np.random.default_rng(4)
    g, _ = _normal_matrices(rng, 300, 10)
    shifted = g - (TRUNCATION * 1e8 * np.trace(g, axis1=1, axis2=2))[:, None, None] * np.eye(10)
    want = []
    for m in shifted:
        try:
            np.linalg.cholesky(m)
            want.append(True)
        except np.linalg.LinAlgError:
            want.append(False)
    want = np.array(want)
    assert 0 < want.sum() < len(want)
    np.testing.assert_array_equal(local_fit.positive_definite(shifted), want)


def _reference_fit(points, normals, c, r, ids, degree):
    """One node's degree-`degree` fit the straightforward way: the stacked
    design matrix of values, weighted gradients and curvatures, its normal
    equations, the truncated eigen-solve; coefficients scaled to a unit
    mean gradient."""
    k = N_COEFFS[degree]
    u = (points[ids] - c) / r
    n = normals[ids]
    rows = np.concatenate([monomial_basis(u)[:, :k], NORMAL_WEIGHT * monomial_gradient_basis(u)[..., :k].reshape(-1, k),
                           CURVATURE_WEIGHT * local_fit.normal_curvature_basis(u, n)[:, :k]])
    target = np.concatenate([np.zeros(len(u)), NORMAL_WEIGHT * n.ravel(), np.zeros(len(u))])
    g = rows.T @ rows
    scale = np.trace(g) / k
    nonlinear = MONOMIAL_DEGREE[:k] >= 2
    g[nonlinear, nonlinear] += RIDGE * scale
    coef = local_fit._eigen_solve(g[None], (rows.T @ target)[None])[0]
    grad = np.einsum("maj,j->ma", monomial_gradient_basis(u)[..., :k], coef)
    return coef / np.linalg.norm(grad, axis=1).mean()


def test_bucket_fit_matches_the_stacked_design_matrix():
    rng = np.random.default_rng(8)
    pts = rng.normal(size=(3000, 3))
    pts[:, 2] = 0.3 * pts[:, 0] ** 2 - 0.1 * pts[:, 1] ** 3 + 0.01 * rng.normal(size=3000)
    nrm = np.stack([-0.6 * pts[:, 0], 0.3 * pts[:, 1] ** 2, np.ones(3000)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    centres = pts[rng.choice(3000, 60, replace=False)]
    radii = rng.uniform(0.3, 1.5, 60)
    offsets, members = spatial.PointIndex(pts).radius_query(centres, radii)
    fits = local_fit.fit_nodes(pts, nrm, centres, radii, offsets, members, 3)
    checked = 0
    for j in range(60):
        ids = members[offsets[j]:offsets[j + 1]]
        for degree in (1, 2, 3):
            if len(ids) < local_fit.MIN_POINTS[degree] or len(ids) > local_fit.MAX_FIT_POINTS:
                continue
            want = _reference_fit(pts, nrm, centres[j], radii[j], ids, degree)
            np.testing.assert_allclose(fits.coeffs[j, degree - 1, :len(want)], want, rtol=1e-7,
                                       atol=1e-8 * np.abs(want).max())
            checked += 1
    assert checked > 100


def _mesh_data(tol):
    sphere = trimesh.creation.icosphere(subdivisions=4)
    keep = sphere.vertices[sphere.faces].mean(axis=1)[:, 2] > 0.0
    mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=True)
    scan = scan_from_arrays(np.asarray(mesh.vertices, float), np.asarray(mesh.vertex_normals, float),
                            np.asarray(mesh.faces, np.int64))
    return prepare(scan, FitOptions(tolerance=tol).check(), Progress(None))


def test_measuring_samples_together_gives_the_radii_of_measuring_node_by_node(monkeypatch):
    """uncovered_radius gathers samples over batches and seed sets and
    measures them in one search (MEASURE_BATCH): the same radii as nodes
    measured one at a time, with or without own points and `exact`."""
    data = _mesh_data(0.004)
    rng = np.random.default_rng(2)
    ids = rng.choice(len(data.points), 120, replace=False)
    c, r = data.points[ids], data.tol * rng.uniform(3.0, 20.0, 120)  # several seed sets
    offsets, members = data.index.radius_query(c, r)
    k = local_fit.fit_nodes(data.points, data.normals, c, r, offsets, members, 2).coeffs[:, 1]
    own = (offsets[:-1], offsets[1:], members)
    exact = rng.random(120) < 0.5
    one = [coverage.uncovered_radius(data, c[j:j + 1], r[j:j + 1], k[j:j + 1],
                                     own=(own[0][j:j + 1], own[1][j:j + 1], members), exact=exact[j:j + 1])[0]
           for j in range(120)]
    plain = [coverage.uncovered_radius(data, c[j:j + 1], r[j:j + 1], k[j:j + 1])[0] for j in range(120)]
    assert 10 < np.sum(np.array(plain) < 1.0) < 110
    for batch in (coverage.MEASURE_BATCH, 50):  # one search, and many
        monkeypatch.setattr(coverage, "MEASURE_BATCH", batch)
        got = coverage.uncovered_radius(data, c, r, k, own=own, exact=exact)
        np.testing.assert_array_equal(got[exact], np.array(one)[exact])
        np.testing.assert_array_equal(got < 1.0, np.array(one) < 1.0)
        np.testing.assert_array_equal(coverage.uncovered_radius(data, c, r, k), plain)


def test_nearest_own_vertex_is_the_nearest_by_distance():
    data = _mesh_data(0.004)
    rng = np.random.default_rng(6)
    b, s, m = 30, 24, 50
    pid = rng.integers(0, len(data.points), (b, m))
    valid = np.arange(m)[None, :] < rng.integers(1, m + 1, b)[:, None]
    x = data.points[pid[:, :s]] + rng.normal(scale=1.2 * data.tol, size=(b, s, 3))
    ok = np.ones((b, s), dtype=bool)
    near, ratio = coverage._near_own_vertices(data, x, ok, pid, data.points[pid], valid, 1.5 * data.tol)
    d = np.linalg.norm(x[:, :, None, :] - data.points[pid][:, None, :, :], axis=-1)
    d[~np.broadcast_to(valid[:, None, :], d.shape)] = np.inf
    own = d.min(axis=2) / (1.5 * data.tol)
    settled = own <= 1.0
    assert 0.05 < settled.mean() < 0.95
    np.testing.assert_allclose(ratio[settled], own[settled], rtol=1e-6)
    assert np.all(near[settled])
    assert np.all(ratio[~settled] <= own[~settled] * (1 + 1e-6))  # the ring can only bring it nearer


def test_spheres_holding_finds_the_pairs_point_pairs_finds():
    rng = np.random.default_rng(9)
    c = rng.random((700, 3))
    r = np.exp(rng.uniform(np.log(0.002), np.log(0.3), 700))  # many size classes
    p = np.r_[rng.random((1500, 3)), c[:50] + 0.5 * r[:50, None] * rng.normal(size=(50, 3)), [[5.0, 5.0, 5.0]]]
    want_p, want_s = sphere_index.SphereIndex(c, r).point_pairs(p)
    got_p, got_s = sphere_index.spheres_holding(p, c, r)
    order = np.lexsort((got_s, got_p))
    assert want_p.size > 1500
    np.testing.assert_array_equal(got_p[order], want_p)
    np.testing.assert_array_equal(got_s[order], want_s)
    for empty in ((np.zeros((0, 3)), c, r), (p, np.zeros((0, 3)), np.zeros(0))):
        assert all(a.size == 0 for a in sphere_index.spheres_holding(*empty))


def test_grid_neighbourhood_is_the_direct_lookup_of_the_27_cells():
    rng = np.random.default_rng(12)
    items = rng.random((3000, 3)) ** 2
    q = np.r_[rng.random((2000, 3)) * 1.2 - 0.1, items[:300]]
    grid = spatial._Grid(items, items.min(axis=0) - 0.05, 0.05)
    start, count = grid.neighbourhood(q)
    table = {int(key): (int(s), int(n)) for key, s, n in zip(grid.keys, grid.start, grid.count)}
    qc = grid.cells_of(q)
    for i in range(0, len(q), 7):
        for j, off in enumerate(spatial._OFFSETS):
            cell = qc[i] + off
            inside = np.all(cell >= 0) and np.all(cell < grid.dims)
            s, n = table.get(int(spatial._pack(cell)), (0, 0)) if inside else (0, 0)
            assert (start[i, j], count[i, j]) == (s, n)
    assert count.sum() > len(q)


@pytest.mark.parametrize("k", [1, 2, 5])
def test_knn_block_pass_finds_the_brute_force_neighbours(k):
    """knn's first pass over the 2 x 2 x 2 block nearest each query (k <=
    BLOCK_K) keeps it exact: the k nearest by brute force, within
    max_distance or not, queries on, near and far from the points."""
    rng = np.random.default_rng(k)
    p = rng.random((3000, 3)) ** 3  # uneven density
    index = spatial.PointIndex(p)
    # Queries on the points, near them, half a base cell or so off (where
    # the block's reach matters) and anywhere.
    off = rng.normal(size=(2000, 3))
    off *= (index.base * rng.uniform(0.3, 1.0, 2000) / np.linalg.norm(off, axis=1))[:, None]
    q = np.r_[p[:400], p[400:1400] + rng.normal(scale=0.003, size=(1000, 3)), p[1000:3000] + off,
              rng.random((300, 3)) * 1.2 - 0.1]
    d2 = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    order = np.argsort(d2, axis=1)[:, :k]
    want = np.sqrt(np.take_along_axis(d2, order, 1))
    for reach in (np.inf, 0.02):
        dist, idx = index.knn(q, k, max_distance=reach)
        inside = want <= reach
        np.testing.assert_allclose(dist[inside], want[inside], rtol=1e-12, atol=1e-15)
        assert np.all(idx[~inside] == -1) and np.all(np.isinf(dist[~inside]))
        np.testing.assert_array_equal(idx[inside], order[inside])
