"""Neighbour search in numpy only: hashed uniform grids, batched queries.

`PointIndex` answers radius queries, k-nearest and nearest-point queries
over a fixed point set; `SphereIndex` finds the spheres that contain points
or overlap segments.  Both bucket their items into uniform grids whose cells
are addressed by a 63-bit key (21 bits per axis), sorted once; a query looks
up the 27 cells around it with np.searchsorted and expands the candidate
pairs with repeat/cumsum arithmetic, in chunks of bounded size, so there is
no per-point Python loop and memory stays bounded.

Grids come in a ladder of cell sizes h0 * 2**j.  A radius query with radius r
uses the finest level with cell >= r (so the 27 cells cover the ball); a
k-nearest query starts at the finest level and moves the queries whose k-th
candidate is not provably the k-th nearest to the next, coarser level, so
dense and sparse regions each cost about the same per query.
"""

from __future__ import annotations

import math

import numpy as np

_BITS = 21
_AXIS = 1 << _BITS
_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.int64)
# Candidate pairs materialised at once (each pair costs ~40 bytes of temporaries).
PAIR_BUDGET = 4_000_000


def _pack(ijk: np.ndarray) -> np.ndarray:
    return (ijk[..., 0] << (2 * _BITS)) | (ijk[..., 1] << _BITS) | ijk[..., 2]


class _Grid:
    """Items bucketed into cubic cells of size h; cells sorted by key."""

    def __init__(self, points: np.ndarray, origin: np.ndarray, h: float):
        self.h = float(h)
        self.origin = origin
        ijk = np.floor((points - origin) / self.h).astype(np.int64)
        self.dims = ijk.max(axis=0) + 1 if len(ijk) else np.ones(3, dtype=np.int64)
        keys = _pack(ijk)
        self.order = np.argsort(keys, kind="stable")
        sorted_keys = keys[self.order]
        self.keys, self.start, self.count = np.unique(sorted_keys, return_index=True, return_counts=True)

    def cells_of(self, queries: np.ndarray) -> np.ndarray:
        return np.floor((queries - self.origin) / self.h).astype(np.int64)

    def neighbourhood(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q, 27) start and count of the items in the cells around each query."""
        q = self.cells_of(queries)[:, None, :] + _OFFSETS[None, :, :]
        valid = np.all((q >= 0) & (q < self.dims), axis=-1)
        keys = _pack(np.where(valid[..., None], q, 0))
        pos = np.searchsorted(self.keys, keys)
        pos = np.minimum(pos, len(self.keys) - 1)
        hit = valid & (self.keys[pos] == keys) if len(self.keys) else np.zeros_like(valid)
        start = np.where(hit, self.start[pos], 0)
        count = np.where(hit, self.count[pos], 0)
        return start, count

    def pairs(self, queries: np.ndarray, query_ids: np.ndarray | None = None, budget: int = PAIR_BUDGET):
        """Yield (query ids (B,), pair counts (B,), item ids) chunks: every item
        in the 27 cells around each query, grouped by query in query order."""
        nq = len(queries)
        if nq == 0 or len(self.keys) == 0:
            return
        ids = np.arange(nq) if query_ids is None else query_ids
        step = max(1, int(budget // 100))
        for lo in range(0, nq, step):
            start, count = self.neighbourhood(queries[lo:lo + step])
            per_query = count.sum(axis=1)
            bounds = _chunk_bounds(per_query, budget)
            for a, b in zip(bounds[:-1], bounds[1:]):
                s, c = start[a:b].ravel(), count[a:b].ravel()
                total = int(c.sum())
                if total == 0:
                    continue
                # Item positions: the run of each cell, concatenated.
                run_start = np.repeat(s - (np.cumsum(c) - c), c)
                yield ids[lo + a:lo + b], per_query[a:b], self.order[run_start + np.arange(total)]


def _chunk_bounds(per_query: np.ndarray, budget: int) -> list[int]:
    """Split consecutive queries so each chunk holds about `budget` pairs."""
    csum = np.cumsum(per_query)
    bounds = [0]
    n = len(per_query)
    while bounds[-1] < n:
        base = csum[bounds[-1] - 1] if bounds[-1] > 0 else 0
        nxt = int(np.searchsorted(csum, base + budget, side="right"))
        bounds.append(min(n, max(nxt, bounds[-1] + 1)))
    return bounds


def _csr_from_pairs(nq: int, qid: np.ndarray, item: np.ndarray, *extra: np.ndarray):
    order = np.argsort(qid, kind="stable")
    counts = np.bincount(qid, minlength=nq)
    offsets = np.zeros(nq + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return (offsets, item[order]) + tuple(e[order] for e in extra)


def _concat(chunks: list[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(chunks) if chunks else np.zeros(0, dtype=dtype)


class PointIndex:
    """Radius, k-nearest and nearest queries over points (N, 3)."""

    def __init__(self, points: np.ndarray, base_cell: float | None = None):
        self.points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(self.points)
        if n:
            lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        else:
            lo = hi = np.zeros(3)
        self.extent = float(max(np.max(hi - lo), 1e-300))
        # Coarsest level: one cell holds everything; finest: limited by the key width.
        self.origin = lo - 1e-9 * self.extent - 1e-300
        self.base = float(base_cell) if base_cell else self._density_cell()
        self.base = max(self.base, self.extent * 2.0 / _AXIS)
        self.levels = max(1, int(math.ceil(math.log2(max(2.0 * self.extent / self.base, 1.0)))) + 1)
        self._grids: dict[int, _Grid] = {}

    def __len__(self) -> int:
        return len(self.points)

    def _density_cell(self) -> float:
        """A cell size that puts a handful of points in the cells where most
        points live, dense regions included (point-weighted occupancy)."""
        n = len(self.points)
        if n < 2:
            return self.extent
        h = self.extent / math.sqrt(n)
        lo = self.points.min(axis=0)
        for _ in range(4):
            keys = _pack(np.floor((self.points - lo) / h).astype(np.int64))
            _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
            busy = float(np.percentile(counts[inverse], 90))
            if 2.0 <= busy <= 8.0:
                break
            h *= math.sqrt(4.0 / busy)
        return h

    def grid(self, level: int) -> _Grid:
        level = int(min(max(level, 0), self.levels - 1))
        g = self._grids.get(level)
        if g is None:
            g = self._grids[level] = _Grid(self.points, self.origin, self.base * 2.0**level)
        return g

    def level_for(self, radius: np.ndarray) -> np.ndarray:
        """Finest grid level whose cell is at least `radius`."""
        r = np.maximum(np.asarray(radius, dtype=np.float64), 1e-300)
        lev = np.ceil(np.log2(np.maximum(r / self.base, 1.0))).astype(np.int64)
        return np.minimum(lev, self.levels - 1)

    # ------------------------------------------------------------ radius
    def radius_query(self, centers: np.ndarray, radii, return_distance: bool = False):
        """Points within `radii` (scalar or (Q,)) of each centre (closed ball).

        Returns CSR (offsets (Q+1,), indices) [, squared distances]."""
        c = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 3)
        nq = len(c)
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (nq,))
        qids, items, d2s = [], [], []
        if len(self.points) and nq:
            lev = self.level_for(r)
            for level in np.unique(lev):
                sel = np.flatnonzero(lev == level)
                g = self.grid(int(level))
                for ids, counts, pid in g.pairs(c[sel], sel):
                    qid = np.repeat(ids, counts)
                    d = self.points[pid] - c[qid]
                    d2 = np.einsum("ij,ij->i", d, d)
                    keep = d2 <= r[qid] ** 2
                    qids.append(qid[keep]), items.append(pid[keep]), d2s.append(d2[keep])
        qid = _concat(qids, np.int64)
        item = _concat(items, np.int64)
        d2 = _concat(d2s, np.float64)
        if qid.size and np.any(qid[1:] < qid[:-1]):
            order = np.argsort(qid, kind="stable")
            qid, item, d2 = qid[order], item[order], d2[order]
        offsets = np.zeros(nq + 1, dtype=np.int64)
        np.cumsum(np.bincount(qid, minlength=nq), out=offsets[1:])
        return (offsets, item, d2) if return_distance else (offsets, item)

    def count_within(self, centers: np.ndarray, radii) -> np.ndarray:
        offsets, _ = self.radius_query(centers, radii)
        return np.diff(offsets)

    # ------------------------------------------------------------- k-NN
    def knn(self, queries: np.ndarray, k: int, max_distance: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points of each query: distances (Q, k) ascending and
        indices (Q, k); padded with inf / -1 when fewer than k points exist
        (or lie within max_distance).  A query that is itself a data point
        finds itself first (distance 0)."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        nq, k = len(q), int(k)
        dist = np.full((nq, k), np.inf)
        idx = np.full((nq, k), -1, dtype=np.int64)
        if nq == 0 or k <= 0 or len(self.points) == 0:
            return dist, idx
        kk = min(k, len(self.points))
        todo = np.arange(nq)
        top = self.levels - 1
        if np.isfinite(max_distance):
            top = int(self.level_for(np.array([max_distance]))[0])
        for level in range(top + 1):
            if todo.size == 0:
                break
            g = self.grid(level)
            # Within the 27 cells, every point closer than h is a candidate;
            # the coarsest level holds every point in one cell.
            last = level == top
            reach = max_distance if last else g.h
            done = np.zeros(nq, dtype=bool)
            for ids, counts, pid in g.pairs(q[todo], todo):
                qid = np.repeat(ids, counts)
                d = self.points[pid] - q[qid]
                bd, bi = _top_k_grouped(counts, np.einsum("ij,ij->i", d, d), pid, kk)
                if last:
                    ok = np.ones(len(ids), dtype=bool)
                    far = bd > reach**2
                    bd[far], bi[far] = np.inf, -1
                else:
                    ok = bd[:, kk - 1] <= reach**2
                dist[ids[ok], :kk] = np.sqrt(bd[ok])
                idx[ids[ok], :kk] = bi[ok]
                done[ids[ok]] = True
            todo = todo[~done[todo]]
        if todo.size and not np.isfinite(max_distance):
            # Only queries far outside the data's box get here: brute force.
            for lo in range(0, todo.size, 64):
                sel = todo[lo:lo + 64]
                d2 = ((q[sel, None, :] - self.points[None, :, :]) ** 2).sum(-1)
                o = np.argsort(d2, axis=1)[:, :kk]
                dist[sel, :kk] = np.sqrt(np.take_along_axis(d2, o, 1))
                idx[sel, :kk] = o
        return dist, idx

    def nearest(self, queries: np.ndarray, max_distance: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and index of the nearest point, (Q,) each; with
        max_distance, inf / -1 for queries farther than that (and cheaper)."""
        d, i = self.knn(queries, 1, max_distance)
        return d[:, 0], i[:, 0]


def _top_k_grouped(counts: np.ndarray, key: np.ndarray, item: np.ndarray, k: int):
    """Pairs grouped in runs of `counts` (one run per query): the k smallest
    keys of each run, ascending, padded with inf / -1 -> (B, k) twice."""
    b = len(counts)
    maxc = int(counts.max()) if b else 0
    out_k = np.full((b, k), np.inf)
    out_i = np.full((b, k), -1, dtype=np.int64)
    if maxc == 0:
        return out_k, out_i
    row = np.repeat(np.arange(b), counts)
    col = np.arange(len(key)) - np.repeat(np.cumsum(counts) - counts, counts)
    if b * maxc <= 4 * len(key) + 1024:
        mat = np.full((b, maxc), np.inf)
        mat[row, col] = key
        if maxc > k:
            part = np.argpartition(mat, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(maxc), (b, maxc))
        vals = np.take_along_axis(mat, part, 1)
        o = np.argsort(vals, axis=1)
        part = np.take_along_axis(part, o, 1)
        vals = np.take_along_axis(vals, o, 1)
        pos = np.cumsum(counts) - counts
        src = np.where(part < counts[:, None], pos[:, None] + part, 0)
        items = np.where(np.isfinite(vals), item[src], -1)
        w = vals.shape[1]
        out_k[:, :w], out_i[:, :w] = vals, items
        return out_k, out_i
    # Very uneven runs: sort instead of padding.
    order = np.lexsort((key, row))
    rank = col  # runs are contiguous, so rank within the run is unchanged by the sort
    keep = rank < k
    out_k[row[keep], rank[keep]] = key[order][keep]
    out_i[row[keep], rank[keep]] = item[order][keep]
    return out_k, out_i


class SphereIndex:
    """Spheres (centres (M, 3), radii (M,)): which contain a point, which
    overlap a segment.  Spheres are grouped by radius (factor 2 classes),
    each class in a grid whose cell is its largest radius plus the query reach."""

    def __init__(self, centers: np.ndarray, radii: np.ndarray):
        self.centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 3)
        self.radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
        m = len(self.radii)
        if m:
            rmin = max(float(self.radii.min()), 1e-300)
            self.klass = np.floor(np.log2(np.maximum(self.radii / rmin, 1.0))).astype(np.int64)
        else:
            self.klass = np.zeros(0, dtype=np.int64)
        self._members = {int(c): np.flatnonzero(self.klass == c) for c in np.unique(self.klass)}
        self._grids: dict[tuple[int, float], _Grid] = {}

    def __len__(self) -> int:
        return len(self.radii)

    def _grid(self, klass: int, reach: float) -> tuple[_Grid, np.ndarray]:
        members = self._members[klass]
        key = (klass, float(reach))
        g = self._grids.get(key)
        if g is None:
            h = float(self.radii[members].max()) + reach
            c = self.centers[members]
            origin = c.min(axis=0) - h
            g = self._grids[key] = _Grid(c, origin, max(h, 1e-300))
        return g, members

    def segment_pairs(self, a: np.ndarray, b: np.ndarray, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(segment ids, sphere ids), sorted by segment, of every sphere whose
        ball (radius + pad) meets segment a[i]-b[i]."""
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3)
        mid = 0.5 * (a + b)
        half = 0.5 * np.linalg.norm(b - a, axis=1)
        seg_out, sph_out = [], []
        if len(a) == 0 or len(self.radii) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        # Bucket segments by half-length too, so long segments do not inflate every cell.
        hmax = float(half.max())
        scale = max(hmax, 1e-300)
        sclass = np.where(half > 0, np.floor(np.log2(np.maximum(half / scale, 1e-30))), -60).astype(np.int64)
        sclass = np.maximum(sclass, -60)
        for sc in np.unique(sclass):
            segs = np.flatnonzero(sclass == sc)
            reach = float(half[segs].max()) + pad
            for klass in self._members:
                g, members = self._grid(klass, reach)
                for ids, counts, local in g.pairs(mid[segs], segs):
                    sid = np.repeat(ids, counts)
                    sph = members[local]
                    d2 = _segment_point_d2(a[sid], b[sid], self.centers[sph])
                    keep = d2 <= (self.radii[sph] + pad) ** 2
                    seg_out.append(sid[keep]), sph_out.append(sph[keep])
        seg = _concat(seg_out, np.int64)
        sph = _concat(sph_out, np.int64)
        order = np.lexsort((sph, seg))
        return seg[order], sph[order]

    def point_pairs(self, points: np.ndarray, pad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(point ids, sphere ids), sorted by point, of every sphere (radius +
        pad) containing each point."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return self.segment_pairs(p, p, pad)


def _segment_point_d2(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Squared distance from points p to segments a-b (rows paired)."""
    ab = b - a
    l2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(l2 > 0, l2, 1.0)
    t = np.clip(np.where(l2 > 0, t, 0.0), 0.0, 1.0)
    d = a + t[:, None] * ab - p
    return np.einsum("ij,ij->i", d, d)


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Euclidean distance from points p to triangles (a, b, c), rows paired
    (Ericson's closest-point regions, vectorized; degenerate triangles fall
    back to their edges)."""
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (p, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
    face = a + v[:, None] * ab + w[:, None] * ac
    best = np.where(inside, _norm(p - face), np.inf)
    # Outside the face region the closest point lies on an edge.
    for e0, e1 in ((a, b), (b, c), (c, a)):
        best = np.minimum(best, np.sqrt(_segment_point_d2(e0, e1, p)))
    return best


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(x, x))


class TriangleIndex:
    """Distance from points to a triangle mesh, looking at most `reach` far."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        tri = self.vertices[self.faces]
        self.center = tri.mean(axis=1)
        self.radius = np.linalg.norm(tri - self.center[:, None, :], axis=2).max(axis=1) if len(tri) else np.zeros(0)
        self.spheres = SphereIndex(self.center, self.radius)

    def distance(self, points: np.ndarray, reach: float) -> np.ndarray:
        """(Q,) distance to the mesh; inf where it is farther than reach."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        if len(p) == 0 or len(self.faces) == 0:
            return out
        step = 200_000
        for lo in range(0, len(p), step):
            pid, tid = self.spheres.point_pairs(p[lo:lo + step], pad=reach)
            if pid.size == 0:
                continue
            f = self.faces[tid]
            v = self.vertices
            d = point_triangle_distance(p[lo + pid], v[f[:, 0]], v[f[:, 1]], v[f[:, 2]])
            np.minimum.at(out, lo + pid, d)
        out[out > reach] = np.inf
        return out
