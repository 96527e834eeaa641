"""core/fit/spatial.py and geometry.py against brute force: k-nearest,
radius, nearest-within, spheres meeting segments and points, point-triangle
distances."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.fit.geometry import TriangleTable, point_triangle_distance, segment_point_d2
from slim_addon.core.fit.sphere_index import SphereIndex
from slim_addon.core.fit.spatial import PointIndex
from slim_addon.core.fit.triangle_index import TriangleIndex


def _uneven_surface(n: int, seed: int = 0) -> np.ndarray:
    """A wavy sheet whose density varies by ~1000x across it."""
    rng = np.random.default_rng(seed)
    u = rng.random((n, 2))
    return np.c_[u[:, 0] ** 3, u[:, 1], 0.1 * np.sin(6 * u[:, 0])]


def _brute_knn(points, queries, k):
    d2 = ((queries[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    order = np.argsort(d2, axis=1, kind="stable")[:, :k]
    return np.sqrt(np.take_along_axis(d2, order, 1)), order


@pytest.mark.parametrize("k", [1, 5, 16])
def test_knn_matches_brute_force_on_uneven_data(k):
    p = _uneven_surface(3000)
    q = np.r_[p[::7], np.random.default_rng(1).random((200, 3))]  # data points and free queries
    d, i = PointIndex(p).knn(q, k)
    bd, _ = _brute_knn(p, q, k)
    np.testing.assert_allclose(d, bd, rtol=0, atol=1e-12)
    # Indices name points at exactly those distances.
    np.testing.assert_allclose(np.linalg.norm(p[i] - q[:, None, :], axis=2), d, atol=1e-12)


def test_knn_pads_when_fewer_points_than_k_and_finds_itself_first():
    p = np.random.default_rng(2).random((4, 3))
    d, i = PointIndex(p).knn(p, 6)
    assert np.all(d[:, 0] == 0) and np.all(i[:, 0] == np.arange(4))
    assert np.all(np.isinf(d[:, 4:])) and np.all(i[:, 4:] == -1)
    assert np.all(np.isfinite(d[:, :4]))


def test_knn_with_duplicates_and_far_queries():
    p = np.repeat(np.random.default_rng(3).random((50, 3)), 3, axis=0)
    q = np.array([[100.0, 100.0, 100.0], [-50.0, 3.0, 1.0]])
    d, _ = PointIndex(p).knn(q, 4)
    bd, _ = _brute_knn(p, q, 4)
    np.testing.assert_allclose(d, bd, atol=1e-9)


def test_nearest_with_max_distance_cuts_off():
    p = _uneven_surface(2000, seed=4)
    q = np.random.default_rng(5).random((500, 3))
    d, i = PointIndex(p).nearest(q, max_distance=0.05)
    bd, bi = _brute_knn(p, q, 1)
    near = bd[:, 0] <= 0.05
    np.testing.assert_allclose(d[near], bd[near, 0], atol=1e-12)
    assert np.all(np.isinf(d[~near])) and np.all(i[~near] == -1)


def test_radius_query_matches_brute_force_with_mixed_radii():
    p = _uneven_surface(4000, seed=6)
    rng = np.random.default_rng(7)
    c = np.r_[p[::40], rng.random((100, 3))]
    r = np.r_[rng.random(len(c) - 1) * 0.08, 5.0]  # the last ball holds everything
    offsets, idx, d2 = PointIndex(p).radius_query(c, r, return_distance=True)
    for j in range(len(c)):
        want = np.flatnonzero(((p - c[j]) ** 2).sum(1) <= r[j] ** 2)
        got = np.sort(idx[offsets[j]:offsets[j + 1]])
        np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(d2, ((p[idx] - np.repeat(c, np.diff(offsets), 0)) ** 2).sum(1), atol=1e-15)


def test_empty_inputs_give_empty_answers():
    idx = PointIndex(np.zeros((0, 3)))
    d, i = idx.knn(np.zeros((2, 3)), 3)
    assert d.shape == (2, 3) and np.all(np.isinf(d)) and np.all(i == -1)
    offsets, items = PointIndex(np.ones((5, 3))).radius_query(np.zeros((0, 3)), 1.0)
    assert offsets.tolist() == [0] and items.size == 0
    seg, sph = SphereIndex(np.zeros((0, 3)), np.zeros(0)).segment_pairs(np.zeros((3, 3)), np.ones((3, 3)))
    assert seg.size == 0 and sph.size == 0


def test_sphere_segment_pairs_match_brute_force():
    rng = np.random.default_rng(8)
    c = rng.random((800, 3))
    r = np.exp(rng.normal(-4, 1, 800))  # radii over a factor ~1000
    a = rng.random((3000, 3))
    b = a + rng.normal(0, 0.03, (3000, 3))
    seg, sph = SphereIndex(c, r).segment_pairs(a, b)
    got = set(zip(seg.tolist(), sph.tolist()))
    aa, bb = np.repeat(a, len(c), 0), np.repeat(b, len(c), 0)
    hit = segment_point_d2(aa, bb, np.tile(c, (len(a), 1))) <= np.tile(r, len(a)) ** 2
    want = set(zip((np.flatnonzero(hit) // len(c)).tolist(), (np.flatnonzero(hit) % len(c)).tolist()))
    assert got == want
    assert np.all(np.diff(seg) >= 0)


def test_sphere_point_pairs_with_pad():
    rng = np.random.default_rng(9)
    c, r = rng.random((300, 3)), rng.random(300) * 0.05
    p = rng.random((1000, 3))
    pid, sid = SphereIndex(c, r).point_pairs(p, pad=0.02)
    d = np.linalg.norm(p[:, None] - c[None], axis=2)
    want = set(zip(*np.nonzero(d <= r + 0.02)))
    assert set(zip(pid.tolist(), sid.tolist())) == {(int(a), int(b)) for a, b in want}


def test_point_triangle_distance_regions():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    cases = {
        (0.2, 0.2, 0.5): 0.5,  # above the face
        (-1.0, -1.0, 0.0): np.sqrt(2.0),  # vertex region of a
        (0.5, -2.0, 0.0): 2.0,  # edge ab
        (1.0, 1.0, 1.0): np.sqrt(0.5 + 1.0),  # edge bc: closest (0.5, 0.5, 0)
        (0.1, 0.1, -0.3): 0.3,  # below the face
    }
    for p, want in cases.items():
        got = point_triangle_distance(np.array([p]), a, b, c)[0]
        assert got == pytest.approx(want, abs=1e-12), p


def test_point_triangle_distance_bounded_by_dense_sampling():
    rng = np.random.default_rng(10)
    n = 400
    a, b, c, p = (rng.normal(size=(n, 3)) for _ in range(4))
    d = point_triangle_distance(p, a, b, c)
    uv = rng.random((20000, 2))
    flip = uv.sum(1) > 1
    uv[flip] = 1 - uv[flip]
    best = np.full(n, np.inf)
    for j in range(0, len(uv), 2000):
        w = uv[j:j + 2000]
        q = a[:, None] + w[None, :, 0, None] * (b - a)[:, None] + w[None, :, 1, None] * (c - a)[:, None]
        best = np.minimum(best, np.linalg.norm(q - p[:, None], axis=2).min(1))
    assert np.all(d <= best + 1e-12)  # a true minimum is never above a sample
    assert np.all(best - d < 0.05)  # and the sampling gets close to it


def test_degenerate_triangles_fall_back_to_edges():
    a = np.array([[0.0, 0, 0], [0.0, 0, 0]])
    b = np.array([[1.0, 0, 0], [0.0, 0, 0]])
    c = np.array([[2.0, 0, 0], [0.0, 0, 0]])  # a segment, then a point
    p = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 3.0]])
    np.testing.assert_allclose(point_triangle_distance(p, a, b, c), [1.0, 3.0])


def test_triangle_table_matches_point_triangle_distance():
    """The precomputed table (the coverage test's ring distances) gives the
    same distances, degenerate triangles included; with a cap, every pair
    within it is exact and every pair beyond it still reads beyond it."""
    rng = np.random.default_rng(12)
    v = rng.normal(size=(60, 3))
    v[50:] = v[0]  # degenerate: points and segments
    f = rng.integers(0, 60, size=(300, 3))
    f[:5] = [[50, 51, 52], [0, 50, 1], [1, 2, 1], [3, 3, 3], [4, 5, 4]]
    tri = rng.integers(0, len(f), 5000)
    p = rng.normal(size=(5000, 3)) * 0.8
    want = point_triangle_distance(p, v[f[tri, 0]], v[f[tri, 1]], v[f[tri, 2]])
    table = TriangleTable(v, f)
    np.testing.assert_allclose(table.distance(p, tri), want, rtol=0, atol=1e-12)
    cap = float(np.median(want))
    capped = table.distance(p, tri, cap)
    near = want <= cap
    np.testing.assert_allclose(capped[near], want[near], rtol=0, atol=1e-12)
    assert np.all(capped[~near] > cap - 1e-12) and np.all(capped[~near] <= want[~near] + 1e-12)


def _mesh_data(v, f, normals, tol):
    class Data:
        points, faces, rings = v, f, None

        def boundary_vertices(self):
            e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
            key, count = np.unique(e[:, 0] * len(v) + e[:, 1], return_counts=True)
            single = key[count == 1]
            return np.unique(np.r_[single // len(v), single % len(v)]).astype(np.int64)

    d = Data()
    d.normals, d.tol = normals, tol
    return d


def test_ring_distance_is_the_nearest_triangle_of_the_one_ring_less_its_sag():
    """scan_distance.ring_distance: min(bound, distance to the triangles
    around the vertex less each one's sag), one run per sample (samples
    with empty rings keep their bound)."""
    import trimesh

    from slim_addon.core.fit.scan_distance import face_sag, ring_distance

    mesh = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    v = np.r_[v, [[5.0, 5.0, 5.0]]]  # a vertex no face uses: an empty ring
    normals = v / np.linalg.norm(v, axis=1, keepdims=True)
    data = _mesh_data(v, f, normals, tol=0.01)
    sag = face_sag(v, normals, f, np.zeros(0, np.int64), 0.01)
    rng = np.random.default_rng(13)
    vertex = np.r_[rng.integers(0, len(v) - 1, 400), len(v) - 1]
    x = v[vertex] + rng.normal(size=(len(vertex), 3)) * 0.1
    bound = np.full(len(x), 0.05)
    got = ring_distance(data, x, vertex, bound)
    want = bound.copy()
    for j, (q, w) in enumerate(zip(x, vertex)):
        rows = np.flatnonzero(np.any(f == w, axis=1))
        if len(rows):
            ring = f[rows]
            d = point_triangle_distance(np.repeat(q[None], len(ring), 0), v[ring[:, 0]], v[ring[:, 1]], v[ring[:, 2]])
            want[j] = min(bound[j], np.maximum(d - sag[rows], 0.0).min())
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert got[-1] == 0.05


def test_face_sag_is_the_arc_sagitta_capped_and_zero_at_borders():
    """A sphere of radius R meshed with edges L: the sag of a smooth surface
    off each flat face is about L^2 / (8 R) (an arc's sagitta), capped at
    MESH_SAG_MAX tolerances; faces touching a hole get none."""
    import trimesh

    from slim_addon.core.fit.constants import MESH_SAG_MAX
    from slim_addon.core.fit.scan_distance import face_sag

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    sag = face_sag(v, n, f, np.zeros(0, np.int64), tol=1.0)
    edges = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2).max(axis=1)
    np.testing.assert_allclose(sag, edges**2 / (8 * 2.0), rtol=0.05)
    capped = face_sag(v, n, f, np.zeros(0, np.int64), tol=0.5 * sag.max() / MESH_SAG_MAX)
    assert capped.max() == pytest.approx(0.5 * sag.max())
    keep = f[:, 0] != 0  # a hole where the faces of vertex 0 were
    holed = f[keep]
    border = _mesh_data(v, holed, n, 1.0).boundary_vertices()
    hs = face_sag(v, n, holed, border, tol=1.0)
    touching = np.isin(holed, border).any(axis=1)
    assert touching.any() and np.all(hs[touching] == 0) and np.all(hs[~touching] > 0)


def test_triangle_index_distance_matches_brute_force():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(11)
    q = rng.normal(size=(600, 3)) * 0.6
    got = TriangleIndex(mesh.vertices, mesh.faces).distance(q, reach=0.3)
    v, f = mesh.vertices, mesh.faces
    brute = np.array([point_triangle_distance(np.repeat(x[None], len(f), 0), v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]).min()
                      for x in q])
    near = brute <= 0.3
    np.testing.assert_allclose(got[near], brute[near], atol=1e-12)
    assert np.all(np.isinf(got[~near]))
