"""The coverage test's shortcuts give the answers of the plain searches:
spatial._cell_expand lists the pairs _expand lists; ring_distance with a
cap decides "within the cap or not" as the exact distance does (in chunks
too); uncovered_radius with `exact` gives the same radius where asked and
the same "off the data or not" elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.fit import coverage, scan_distance, spatial, sphere_index
from slim_addon.core.fit.local_fit import fit_nodes
from slim_addon.core.fit.options import FitOptions, Progress
from slim_addon.core.fit.preparation import prepare
from slim_addon.core.formats.scan_io import scan_from_arrays

trimesh = pytest.importorskip("trimesh")


def _collect(chunks):
    """(row of each pair, position) over every chunk, in order."""
    rows, pos = [], []
    for a, b, counts, p in chunks:
        rows.append(np.repeat(np.arange(a, b), counts)), pos.append(p)
    return np.concatenate(rows), np.concatenate(pos)


@pytest.mark.parametrize("cell_pairs", [spatial.CELL_PAIRS, 10])
def test_cell_expand_lists_the_pairs_expand_lists(monkeypatch, cell_pairs):
    """Per distinct query cell then per query, the same chunks and the same
    candidate positions in the same order (and the query-by-query path
    when the cells' lists are too long)."""
    monkeypatch.setattr(spatial, "CELL_PAIRS", cell_pairs)
    rng = np.random.default_rng(3)
    p = rng.random((4000, 3)) ** 2  # uneven density
    index = spatial.PointIndex(p)
    q = np.r_[p[::5] + rng.normal(scale=0.01, size=(800, 3)), rng.random((300, 3)) * 1.4 - 0.2]
    for level in (0, 2):
        inverse, start, count = index.grid(level).cell_runs(q)
        per_cell = count.sum(axis=1)
        for rows in (np.arange(len(q)), np.flatnonzero(per_cell[inverse] >= 6)):
            want = list(spatial._expand(start[inverse[rows]], count[inverse[rows]], budget=700))
            got = list(spatial._cell_expand(inverse[rows], start, count, per_cell, budget=700))
            assert [(a, b) for a, b, _, _ in got] == [(a, b) for a, b, _, _ in want]
            for (_, _, gc, gp), (_, _, wc, wp) in zip(got, want):
                np.testing.assert_array_equal(gc, wc)
                np.testing.assert_array_equal(gp, wp)
            assert len(_collect(got)[1]) > len(rows)


def _mesh_data(mesh, tol=0.01):
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    scan = scan_from_arrays(v, np.asarray(mesh.vertex_normals, dtype=np.float64), f)
    return prepare(scan, FitOptions(tolerance=tol).check(), Progress(None))


def _open_cap():
    """An icosphere's upper half: an open mesh with a rim."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    keep = sphere.vertices[sphere.faces].mean(axis=1)[:, 2] > 0.0
    return trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=True)


@pytest.mark.parametrize("pairs", [scan_distance.RING_PAIRS, 7])
def test_ring_distance_with_a_cap_decides_within_or_not_like_the_exact_distance(monkeypatch, pairs):
    data = _mesh_data(_open_cap())
    rng = np.random.default_rng(5)
    vertex = rng.integers(0, len(data.points), 3000)
    x = data.points[vertex] + rng.normal(scale=2.5 * data.tol, size=(len(vertex), 3))
    bound = np.linalg.norm(x - data.points[vertex], axis=1)
    exact = scan_distance.ring_distance(data, x, vertex, bound)
    monkeypatch.setattr(scan_distance, "RING_PAIRS", pairs)
    for cap in (0.5 * data.tol, 1.5 * data.tol, 3.0 * data.tol):
        got = scan_distance.ring_distance(data, x, vertex, bound, cap)
        near = exact <= cap
        assert 0.05 < near.mean() < 0.999
        np.testing.assert_array_equal(got <= cap, near)
        assert np.all(got[~near] <= exact[~near])  # above the cap: a lower bound (or the bound)
    np.testing.assert_array_equal(scan_distance.ring_distance(data, x, vertex, bound), exact)


def _rim_nodes(data, count=300, seed=2):
    """Nodes on points of the open cap with supports of 3-12 tolerances,
    fitted with their own points: many leave the data past the rim."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(len(data.points), count, replace=False)
    c = data.points[ids]
    r = data.tol * rng.uniform(3.0, 12.0, count)
    offsets, members = data.index.radius_query(c, r)
    fits = fit_nodes(data.points, data.normals, c, r, offsets, members, 2)
    return c, r, fits.coeffs[:, 1], (offsets[:-1], offsets[1:], members)


def test_uncovered_radius_stops_early_only_where_the_radius_is_not_wanted():
    data = _mesh_data(_open_cap(), tol=0.004)
    c, r, k, own = _rim_nodes(data)
    full = coverage.uncovered_radius(data, c, r, k, own=own)
    exact = np.random.default_rng(7).random(len(c)) < 0.5
    got = coverage.uncovered_radius(data, c, r, k, own=own, exact=exact)
    off = full < 1.0
    assert off[exact].sum() >= 5 and off[~exact].sum() >= 5
    np.testing.assert_array_equal(got[exact], full[exact])
    np.testing.assert_array_equal(got < 1.0, off)
    assert np.all(got[~exact] >= full[~exact])  # a miss found first, not necessarily the nearest


def test_point_pairs_unsorted_are_the_sorted_pairs_in_another_order():
    rng = np.random.default_rng(9)
    c, r = rng.random((500, 3)), rng.uniform(0.01, 0.2, 500)
    p = rng.random((800, 3))
    index = sphere_index.SphereIndex(c, r)
    pid, sph = index.point_pairs(p, pad=0.03)
    upid, usph = index.point_pairs(p, pad=0.03, sort=False)
    assert pid.size > 800
    order = np.lexsort((usph, upid))
    np.testing.assert_array_equal(upid[order], pid)
    np.testing.assert_array_equal(usph[order], sph)
    inside = np.linalg.norm(p[pid] - c[sph], axis=1) <= r[sph] + 0.03
    assert inside.all()


def test_cell_runs_look_up_the_27_cells_around_each_query_cell():
    """_Level.cell_runs against a direct lookup: each of the 27 cells
    around a query's cell (_OFFSETS order) by its Morton code, empty where
    outside the grid or holding no point."""
    rng = np.random.default_rng(4)
    p = rng.random((3000, 3)) ** 3
    index = spatial.PointIndex(p)
    q = np.r_[p[::3], rng.random((400, 3)) * 1.6 - 0.3]  # some far outside the grid
    for level in (0, 1, 3):
        g = index.grid(level)
        inverse, start, count = g.cell_runs(q)
        qc = np.clip(np.floor((q - g.origin) / g.h).astype(np.int64), -2, g.side + 1)
        cells = qc[:, None, :] + spatial._OFFSETS[None, :, :]
        valid = np.all((cells >= 0) & (cells < g.side), axis=-1)
        want = np.zeros(cells.shape[:2], dtype=np.int64)
        table = dict(zip(g.keys.tolist(), g.count.tolist()))
        codes = spatial.morton_codes(np.where(valid[..., None], cells, 0))
        for (a, b) in zip(*np.nonzero(valid)):
            want[a, b] = table.get(int(codes[a, b]), 0)
        np.testing.assert_array_equal(count[inverse], want)
        assert want.sum() > len(q)
        occupied = want > 0
        np.testing.assert_array_equal(np.take(g.keys, np.searchsorted(g.start, start[inverse][occupied])),
                                      codes[occupied])
