"""The tiles of a tiled fit (tiles.py): an adaptive octree over the scan's
bounding cube whose cells split while they hold more than `tile_points`
points, counted at FINE_LEVEL in chunks so a memory-mapped scan is only
read; and each tile's members, its core cell grown by an overlap band."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .spatial import morton_codes

TILE_POINTS = 250_000  # points a tile holds at most (before its band): a tile's fit peaks at ~2 KB per point (its band included)
FINE_LEVEL = 9  # the octree level tiles are counted at (512^3 cells); tiles stop splitting 3 levels above


def bounds(pts, chunk: int = 2_000_000) -> tuple[np.ndarray, np.ndarray]:
    """The points' bounding box, read in chunks (a memory-mapped scan stays on disk)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for s in range(0, len(pts), chunk):
        p = np.asarray(pts[s:s + chunk], dtype=np.float64)
        lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
    return lo, hi


@dataclass
class TilePlan:
    """The adaptive octree of tiles over the cube [lo, lo + size)^3."""
    lo: np.ndarray
    size: float
    levels: np.ndarray  # (T,) octree level of each tile (cell)
    ijk: np.ndarray  # (T, 3) cell index at that level
    inner: list  # [(level, ijk)] cells above the tiles, parents before children

    @property
    def count(self) -> int:
        return len(self.levels)

    def boxes(self, overlap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        edge = self.size / (2.0 ** self.levels)
        a = self.lo + self.ijk * edge[:, None]
        return a - overlap * edge[:, None], a + edge[:, None] * (1.0 + overlap)

    def owner(self, x: np.ndarray) -> np.ndarray:
        """The tile whose core cell holds each position (-1: an empty cell)."""
        out = np.full(len(x), -1, dtype=np.int64)
        for level in np.unique(self.levels):
            sel = np.flatnonzero(self.levels == level)
            side = 1 << int(level)
            ijk = np.clip(np.floor((x - self.lo) / self.size * side).astype(np.int64), 0, side - 1)
            key = (ijk[:, 0] * side + ijk[:, 1]) * side + ijk[:, 2]
            tkey = (self.ijk[sel, 0] * side + self.ijk[sel, 1]) * side + self.ijk[sel, 2]
            order = np.argsort(tkey)
            pos = np.clip(np.searchsorted(tkey[order], key), 0, len(sel) - 1)
            hit = tkey[order][pos] == key
            out[hit] = sel[order[pos[hit]]]
        return out


def plan_tiles(points: np.ndarray, tile_points: int = TILE_POINTS, chunk: int = 2_000_000) -> TilePlan:
    """Split the bounding cube until no tile holds more than tile_points
    (cells of FINE_LEVEL counted in chunks; the points are only read)."""
    n = len(points)
    lo, hi = bounds(points, chunk)
    size = float(np.max(hi - lo)) * (1 + 1e-9) + 1e-300
    lo = lo - 1e-9 * size
    size *= 1 + 2e-9
    side = 1 << FINE_LEVEL
    cells, counts = [], []
    for s in range(0, n, chunk):
        ijk = np.clip(np.floor((np.asarray(points[s:s + chunk], dtype=np.float64) - lo) / size * side)
                      .astype(np.int64), 0, side - 1)
        u, c = np.unique(morton_codes(ijk), return_counts=True)
        cells.append(u), counts.append(c)
    code = np.concatenate(cells)
    cnt = np.concatenate(counts)
    code, inv = np.unique(code, return_inverse=True)
    cnt = np.bincount(inv, weights=cnt).astype(np.int64)
    levels, keys, inner = [], [], []
    active = np.array([0], dtype=np.int64)  # Morton keys of cells at this level
    for level in range(0, FINE_LEVEL - 2):
        shift = 3 * (FINE_LEVEL - level)
        mine = code >> shift
        sel = np.isin(mine, active)
        ukey = np.unique(mine[sel])
        ucount = np.bincount(np.searchsorted(ukey, mine[sel]), weights=cnt[sel], minlength=len(ukey))
        split = (ucount > tile_points) & (level < FINE_LEVEL - 3)
        levels.append(np.full(int((~split).sum()), level)), keys.append(ukey[~split])
        inner += [(level, k) for k in ukey[split]]
        active = ((ukey[split][:, None] << 3) + np.arange(8)[None, :]).ravel()
        if active.size == 0:
            break
    levels = np.concatenate(levels)
    keys = np.concatenate(keys)
    order = np.lexsort((keys << (3 * (FINE_LEVEL - levels)), ))  # Z-order of the tiles
    levels, keys = levels[order], keys[order]
    return TilePlan(lo, size, levels, _decode(keys, levels), [(lv, _decode(np.array([k]), np.array([lv]))[0])
                                                              for lv, k in inner])


def _decode(keys: np.ndarray, levels: np.ndarray) -> np.ndarray:
    ijk = np.zeros((len(keys), 3), dtype=np.int64)
    for bit in range(int(levels.max()) if len(levels) else 0):
        for axis in range(3):
            ijk[:, axis] |= ((keys >> (3 * bit + 2 - axis)) & 1) << bit
    return ijk


def tile_members(points: np.ndarray, plan: TilePlan, overlap: float, chunk: int = 2_000_000):
    """Per tile, the ids of the points in its cell grown by `overlap` x its
    edge (CSR: offsets, ids) and each point's owning tile."""
    n = len(points)
    a, b = plan.boxes(overlap)
    owner = np.empty(n, dtype=np.int64)
    ids, tiles = [], []
    for s in range(0, n, chunk):
        p = np.asarray(points[s:s + chunk], dtype=np.float64)
        owner[s:s + len(p)] = plan.owner(p)
        by_x = np.argsort(p[:, 0], kind="stable")
        xs = p[by_x, 0]
        for t in range(plan.count):  # per tile, only the points in its x slab
            sl = by_x[np.searchsorted(xs, a[t, 0]):np.searchsorted(xs, b[t, 0])]
            inside = np.sort(sl[np.all((p[sl] >= a[t]) & (p[sl] < b[t]), axis=1)])
            ids.append(inside + s), tiles.append(np.full(len(inside), t))
    ids, tiles = np.concatenate(ids), np.concatenate(tiles)
    order = np.argsort(tiles, kind="stable")
    offsets = np.zeros(plan.count + 1, dtype=np.int64)
    np.cumsum(np.bincount(tiles, minlength=plan.count), out=offsets[1:])
    return offsets, ids[order], owner
