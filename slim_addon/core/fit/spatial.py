"""Neighbour search in numpy only: hashed uniform grids, batched queries.

`PointIndex` answers radius queries, k-nearest and nearest-point queries
over a fixed point set (`SphereIndex`, in sphere_index.py, finds the
spheres that contain points or overlap segments on the same grids).  Both bucket their items into uniform grids whose cells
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
# Candidate pairs materialised at once (each pair costs ~40 bytes of
# temporaries): chunks that stay in cache; 4M-pair chunks ran ~20 % slower.
PAIR_BUDGET = 500_000
# A k-nearest query's candidates are listed once per distinct query cell
# (a query's pairs are then one run of that list) while the list holds at
# most this many positions (8 bytes each); larger lists go query by query.
CELL_PAIRS = 4_000_000
# knn() for at most this many neighbours first searches the 2 x 2 x 2 block
# of base cells nearest each query (points within half a cell): for the
# nearest point (coverage samples) that settles most queries with a third
# of the candidates (bunny: 0.41 -> 0.28 s); for 2 it already costs more
# than it saves (the second-nearest queries are samples off the data).
BLOCK_K = 1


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
        """(Q, 27) start and count of the items in the cells around each query
        (looked up once per distinct query cell)."""
        qc = self.cells_of(queries)
        qkeys = _pack(np.clip(qc, -1, _AXIS - 2) + 1)  # shifted so -1 stays packable
        ukeys, first, inverse = np.unique(qkeys, return_index=True, return_inverse=True)
        # The 27 cells' keys and validity from each axis' three coordinates
        # (packing is per axis), in _OFFSETS order: no (U, 27, 3) temporaries.
        near = qc[first][:, :, None] + np.array([-1, 0, 1])  # (U, axis, offset)
        inside = (near >= 0) & (near < self.dims[None, :, None])
        near = np.where(inside, near, 0)
        keys = ((near[:, 0, :, None, None] << (2 * _BITS)) | (near[:, 1, None, :, None] << _BITS)
                | near[:, 2, None, None, :]).reshape(-1, 27)
        valid = (inside[:, 0, :, None, None] & inside[:, 1, None, :, None]
                 & inside[:, 2, None, None, :]).reshape(-1, 27)
        keys = np.where(valid, keys, 0)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        hit = valid & (self.keys[pos] == keys)
        start = np.where(hit, self.start[pos], 0)
        count = np.where(hit, self.count[pos], 0)
        return start[inverse], count[inverse]

    def pairs(self, queries: np.ndarray, query_ids: np.ndarray | None = None, budget: int = PAIR_BUDGET,
              cells: tuple[np.ndarray, np.ndarray] | None = None):
        """Yield (query ids (B,), pair counts (B,), item ids) chunks: every item
        in the 27 cells around each query, grouped by query in query order.
        `cells` may pass a precomputed neighbourhood(queries)."""
        nq = len(queries)
        if nq == 0 or len(self.keys) == 0:
            return
        ids = np.arange(nq) if query_ids is None else query_ids
        start, count = self.neighbourhood(queries) if cells is None else cells
        per_query = count.sum(axis=1)
        bounds = _chunk_bounds(per_query, budget)
        for a, b in zip(bounds[:-1], bounds[1:]):
            s, c = start[a:b].ravel(), count[a:b].ravel()
            total = int(c.sum())
            if total == 0:
                continue
            # Item positions: the run of each cell, concatenated.
            run_start = np.repeat(s - (np.cumsum(c) - c), c)
            yield ids[a:b], per_query[a:b], self.order[run_start + np.arange(total)]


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


def _concat(chunks: list[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(chunks) if chunks else np.zeros(0, dtype=dtype)


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of x so two zero bits follow each (Morton)."""
    x = x & 0x1FFFFF
    x = (x | (x << 32)) & 0x1F00000000FFFF
    x = (x | (x << 16)) & 0x1F0000FF0000FF
    x = (x | (x << 8)) & 0x100F00F00F00F00F
    x = (x | (x << 4)) & 0x10C30C30C30C30C3
    x = (x | (x << 2)) & 0x1249249249249249
    return x


def morton_codes(ijk: np.ndarray) -> np.ndarray:
    """Morton (Z-order) codes of integer cells (..., 3), 21 bits per axis:
    sorting by them makes every octree cell a contiguous run."""
    return (_spread_bits(ijk[..., 0]) << 2) | (_spread_bits(ijk[..., 1]) << 1) | _spread_bits(ijk[..., 2])


class _Level:
    """One level of the Morton grid: cells of size base * 2**level are runs
    of the Morton-sorted points (code >> 3*level)."""

    def __init__(self, codes: np.ndarray, level: int, h: float, origin: np.ndarray):
        self.level, self.h, self.origin = level, h, origin
        cell = codes >> (3 * level)
        first = np.r_[True, cell[1:] != cell[:-1]] if len(cell) else np.zeros(0, bool)
        self.start = np.flatnonzero(first)
        self.keys = cell[self.start]
        self.count = np.diff(np.r_[self.start, len(cell)])
        self.side = 1 << (_BITS - level)  # cells per axis

    def neighbourhood(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q, 27) start (into the sorted points) and count of the cells around
        each query, looked up once per distinct query cell."""
        inverse, start, count = self.cell_runs(queries)
        return start[inverse], count[inverse]

    def cell_runs(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """neighbourhood() per distinct query cell: (inverse (Q,), the cell
        of each query; start and count (U, 27) of the cells around each)."""
        qc = np.floor((queries - self.origin) / self.h).astype(np.int64)
        return self._runs(qc, np.array([-1, 0, 1]))

    def block_runs(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """cell_runs() for the 2 x 2 x 2 block of cells nearest each query
        (on each axis its cell and the neighbour on its nearer side), which
        holds every point within h / 2 of it: (inverse (Q,), the block of
        each query; start and count (U, 8) of its cells)."""
        f = (queries - self.origin) / self.h
        low = np.floor(f).astype(np.int64)
        low -= (f - low < 0.5)
        return self._runs(low, np.array([0, 1]))

    def _runs(self, qc: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The runs of the cells qc + (i, j, k), i, j, k in `steps` (x-major,
        _OFFSETS order for -1, 0, 1), per distinct qc."""
        qc = np.clip(qc, -2, self.side + 1)
        shifted = qc + 2  # non-negative, packable
        qkey = (shifted[:, 0] << 42) | (shifted[:, 1] << 21) | shifted[:, 2]
        _, first, inverse = np.unique(qkey, return_index=True, return_inverse=True)
        # The cells' Morton codes from each axis' spread coordinates (3 x
        # len(steps) spreads per cell, not one per cell and axis).
        near = qc[first][:, :, None] + steps  # (U, axis, step)
        inside = (near >= 0) & (near < self.side)
        bits = _spread_bits(np.clip(near, 0, self.side - 1))
        n = len(steps) ** 3
        keys = ((bits[:, 0, :, None, None] << 2) | (bits[:, 1, None, :, None] << 1)
                | bits[:, 2, None, None, :]).reshape(-1, n)
        valid = (inside[:, 0, :, None, None] & inside[:, 1, None, :, None]
                 & inside[:, 2, None, None, :]).reshape(-1, n)
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        hit = valid & (self.keys[pos] == keys)
        return inverse.reshape(-1), np.where(hit, self.start[pos], 0), np.where(hit, self.count[pos], 0)


def _expand(start: np.ndarray, count: np.ndarray, budget: int = PAIR_BUDGET):
    """Yield (row slice lo, hi, pair counts (B,), positions) for the runs
    (start, count) (Q, C) of each query row, chunked to about `budget` pairs."""
    per_query = count.sum(axis=1)
    bounds = _chunk_bounds(per_query, budget)
    for a, b in zip(bounds[:-1], bounds[1:]):
        s, c = start[a:b].ravel(), count[a:b].ravel()
        total = int(c.sum())
        if total == 0:
            continue
        run_start = np.repeat(s - (np.cumsum(c) - c), c)
        yield a, b, per_query[a:b], run_start + np.arange(total)


def _cell_expand(inverse: np.ndarray, start: np.ndarray, count: np.ndarray, per_cell: np.ndarray,
                 budget: int = PAIR_BUDGET):
    """_expand(start[inverse], count[inverse]) (the same chunks, the same
    positions in the same order), cheaper: the 27 runs around each distinct
    cell are concatenated once, so a query's pairs are one run of that
    (while the cells' candidates fit in CELL_PAIRS)."""
    if int(per_cell.sum()) > CELL_PAIRS:
        yield from _expand(start[inverse], count[inverse], budget)
        return
    s, c = start.ravel(), count.ravel()
    cell_pos = np.repeat(s - (np.cumsum(c) - c), c) + np.arange(int(c.sum()))
    cell_first = np.cumsum(per_cell) - per_cell
    per_query = per_cell[inverse]
    bounds = _chunk_bounds(per_query, budget)
    for a, b in zip(bounds[:-1], bounds[1:]):
        n = per_query[a:b]
        total = int(n.sum())
        if total == 0:
            continue
        yield a, b, n, cell_pos[np.repeat(cell_first[inverse[a:b]] - (np.cumsum(n) - n), n) + np.arange(total)]


class PointIndex:
    """Radius, k-nearest and nearest queries over points (N, 3).

    Points are sorted once in Morton order of a fine base grid; the cells of
    every coarser level (cell size doubling) are then contiguous runs of the
    same sorted array, so all levels share one sort and candidate gathers
    read memory in runs."""

    def __init__(self, points: np.ndarray, base_cell: float | None = None):
        self.points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(self.points)
        if n:
            lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        else:
            lo = hi = np.zeros(3)
        self.extent = float(max(np.max(hi - lo), 1e-300))
        self.origin = lo - 1e-9 * self.extent
        self.base = float(base_cell) if base_cell else self._density_cell(lo)
        self.base = max(self.base, self.extent * 1.001 / (_AXIS - 4))
        self.levels = max(1, int(math.ceil(math.log2(max(2.0 * self.extent / self.base, 1.0)))) + 1)
        self.levels = min(self.levels, _BITS)
        ijk = np.floor((self.points - self.origin) / self.base).astype(np.int64)
        codes = morton_codes(np.clip(ijk, 0, _AXIS - 1))
        self.order = np.argsort(codes, kind="stable")
        self._codes = codes[self.order]
        self.sorted = self.points[self.order]
        self._levels: dict[int, _Level] = {}

    def __len__(self) -> int:
        return len(self.points)

    def _density_cell(self, lo: np.ndarray) -> float:
        """A cell size that puts a handful of points in the cells where most
        points live, dense regions included (point-weighted occupancy)."""
        n = len(self.points)
        if n < 2:
            return self.extent
        h = self.extent / math.sqrt(n)
        for _ in range(4):
            ijk = np.floor((self.points - lo) / h).astype(np.int64)
            keys = (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]
            _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
            busy = float(np.percentile(counts[inverse], 90))
            if 2.0 <= busy <= 8.0:
                break
            h *= math.sqrt(4.0 / busy)
        return h

    def grid(self, level: int) -> _Level:
        level = int(min(max(level, 0), self.levels - 1))
        g = self._levels.get(level)
        if g is None:
            g = self._levels[level] = _Level(self._codes, level, self.base * 2.0**level, self.origin)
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
        huge = r >= 2 * self.extent + np.linalg.norm(c - self.origin - 0.5 * self.extent, axis=1)
        if len(self.points) and nq:
            lev = self.level_for(r)
            for level in np.unique(lev[~huge]):
                sel = np.flatnonzero((lev == level) & ~huge)
                start, count = self.grid(int(level)).neighbourhood(c[sel])
                for a, b, counts, pos in _expand(start, count):
                    qid = np.repeat(sel[a:b], counts)
                    d = np.take(self.sorted, pos, axis=0) - np.take(c, qid, axis=0)  # take: row gathers ~2x faster
                    d2 = np.einsum("ij,ij->i", d, d)
                    keep = d2 <= r[qid] ** 2
                    qids.append(qid[keep]), items.append(self.order[pos[keep]]), d2s.append(d2[keep])
            for q in np.flatnonzero(huge):  # a ball holding everything (a root node)
                d = self.points - c[q]
                qids.append(np.full(len(d), q)), items.append(np.arange(len(d)))
                d2s.append(np.einsum("ij,ij->i", d, d))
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
    def knn(self, queries: np.ndarray, k: int, max_distance: float = np.inf,
            single_level: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points of each query: distances (Q, k) ascending and
        indices (Q, k); padded with inf / -1 when fewer than k points exist
        (or lie within max_distance).  A query that is itself a data point
        finds itself first (distance 0).  single_level (with a finite
        max_distance) looks only at the one grid level that covers
        max_distance: cheaper when that distance is short."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        nq, k = len(q), int(k)
        dist = np.full((nq, k), np.inf)
        idx = np.full((nq, k), -1, dtype=np.int64)
        if nq == 0 or k <= 0 or len(self.points) == 0:
            return dist, idx
        kk = min(k, len(self.points))
        top = self.levels - 1
        if np.isfinite(max_distance):
            top = int(self.level_for(np.array([max_distance]))[0])
        todo = np.arange(nq)
        first = top if (single_level and np.isfinite(max_distance)) else 0
        g = self.grid(0)
        half2 = (0.5 * g.h * (1 - 1e-9)) ** 2
        if first == 0 and kk <= BLOCK_K and max_distance**2 >= half2 and top > 0:
            # First the 8 cells nearest each query (its 2 x 2 x 2 block),
            # which hold every point within half a cell of it: a third of
            # the 27 cells' candidates, enough for most of a few nearest.
            inverse, start, count = g.block_runs(q)
            todo = self._knn_pass(q, todo, inverse, start, count, half2, False, kk, dist, idx, busy_factor=1)
        for level in range(first, top + 1):
            if todo.size == 0:
                break
            g = self.grid(level)
            last = level == top
            # Every point closer than h lies in the 27 cells around a query.
            reach2 = max_distance**2 if last else g.h**2
            inverse, start, count = g.cell_runs(q[todo])
            todo = self._knn_pass(q, todo, inverse, start, count, reach2, last, kk, dist, idx)
        if todo.size and not np.isfinite(max_distance):
            # Only queries far outside the data's box get here: brute force.
            for lo in range(0, todo.size, 64):
                sel = todo[lo:lo + 64]
                d2 = ((q[sel, None, :] - self.points[None, :, :]) ** 2).sum(-1)
                o = np.argsort(d2, axis=1)[:, :kk]
                dist[sel, :kk] = np.sqrt(np.take_along_axis(d2, o, 1))
                idx[sel, :kk] = o
        return dist, idx

    def _knn_pass(self, q, todo, inverse, start, count, reach2: float, last: bool, kk: int, dist, idx,
                  busy_factor: int = 2) -> np.ndarray:
        """One knn() pass over the queries `todo` (their cells' candidate runs
        `start, count` per distinct cell, `inverse`): queries with kk points
        within sqrt(reach2) (any, on the `last` pass) get them in dist / idx;
        returns the rest."""
        per_cell = count.sum(axis=1)
        if not last:  # cells holding fewer than 2k points rarely hold k within h
            busy = per_cell[inverse] >= busy_factor * kk
            inverse, batch = inverse[busy], todo[busy]
        else:
            batch = todo
        done = np.zeros(len(q), dtype=bool)
        for a, b, counts, pos in _cell_expand(inverse, start, count, per_cell):
            ids = batch[a:b]
            qid = np.repeat(np.arange(b - a), counts)
            d = np.take(self.sorted, pos, axis=0) - np.take(q[ids], qid, axis=0)  # take: row gathers ~2x faster
            d2 = np.einsum("ij,ij->i", d, d)
            near = d2 <= reach2
            within = np.bincount(qid[near], minlength=b - a)
            ok = within >= kk if not last else np.ones(b - a, dtype=bool)
            keep = near & ok[qid]
            pick = _top_1_grouped if kk == 1 else _top_k_grouped
            bd, bp = pick(within * ok, d2[keep], pos[keep], kk)
            rows = np.flatnonzero(ok)
            dist[ids[rows], :kk] = np.sqrt(bd[rows])
            idx[ids[rows], :kk] = np.where(bp[rows] >= 0, self.order[np.maximum(bp[rows], 0)], -1)
            done[ids[rows]] = True
        return todo[~done[todo]]

    def nearest(self, queries: np.ndarray, max_distance: float = np.inf,
                single_level: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and index of the nearest point, (Q,) each; with
        max_distance, inf / -1 for queries farther than that (and cheaper)."""
        d, i = self.knn(queries, 1, max_distance, single_level)
        return d[:, 0], i[:, 0]


def _top_k_grouped(counts: np.ndarray, key: np.ndarray, item: np.ndarray, k: int):
    """Pairs grouped in runs of `counts` (one run per query): the k smallest
    keys (>= 0) of each run, ascending, padded with inf / -1 -> (B, k) twice."""
    b = len(counts)
    out_k = np.full((b, k), np.inf)
    out_i = np.full((b, k), -1, dtype=np.int64)
    if len(key) == 0:
        return out_k, out_i
    row = np.repeat(np.arange(b), counts)
    col = np.arange(len(key)) - np.repeat(np.cumsum(counts) - counts, counts)
    # One float sort key, run index + key scaled into [0, 1): much faster
    # than a two-key lexsort, and runs stay contiguous, so the position
    # within a run after sorting is the rank.
    top = float(key.max())
    frac = key / (top * (1 + 1e-9)) if top > 0 else np.zeros_like(key)
    order = np.argsort(row + frac, kind="quicksort")
    keep = col < k
    out_k[row[keep], col[keep]] = key[order][keep]
    out_i[row[keep], col[keep]] = item[order][keep]
    return out_k, out_i


def _top_1_grouped(counts: np.ndarray, key: np.ndarray, item: np.ndarray, k: int = 1):
    """_top_k_grouped for k = 1 without a sort: each run's minimum by
    np.minimum.reduceat, its item the run's first pair holding it."""
    b = len(counts)
    out_k = np.full((b, 1), np.inf)
    out_i = np.full((b, 1), -1, dtype=np.int64)
    rows = np.flatnonzero(counts)
    if len(key) == 0 or rows.size == 0:
        return out_k, out_i
    starts = (np.cumsum(counts) - counts)[rows]
    low = np.minimum.reduceat(key, starts)
    run = np.repeat(np.arange(rows.size), counts[rows])
    first = np.flatnonzero(key == low[run])
    take = first[np.r_[True, run[first[1:]] != run[first[:-1]]]]
    out_k[rows, 0] = low
    out_i[rows, 0] = item[take]
    return out_k, out_i
