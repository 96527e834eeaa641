"""The polygonizer's lattice: hashed cube-lattice points with their values
of f (nudged off the zero set), and the Kuhn tetrahedra with the marching-
tetrahedra case tables that cut its cells (polygonize.py, steps 2-4).
"""

from __future__ import annotations

from itertools import permutations

import numpy as np

from ..errors import SlimInputError
from .field import SlimField

TAU = 0.1  # lattice points are kept at least ~TAU * h away from the zero set
EXTEND_CELLS = 1.0  # f is extended this many cells past the supports (SlimField.evaluate_extended)


# ---------------------------------------------------------------- Kuhn tetrahedra and their case tables
def _kuhn_tetrahedra() -> np.ndarray:
    """(6, 4) corner codes (bit 0 = +x, 1 = +y, 2 = +z) of the positively
    oriented Kuhn tetrahedra of the unit cube."""
    corner = lambda code: np.array([code & 1, (code >> 1) & 1, (code >> 2) & 1], dtype=np.float64)
    tets = []
    for axes in permutations(range(3)):
        codes = [0, 1 << axes[0], (1 << axes[0]) | (1 << axes[1]), 7]
        p = [corner(c) for c in codes]
        if np.linalg.det(np.stack([p[1] - p[0], p[2] - p[0], p[3] - p[0]])) < 0:
            codes[2], codes[3] = codes[3], codes[2]
        tets.append(codes)
    return np.array(tets, dtype=np.int64)


TET_CORNERS = _kuhn_tetrahedra()
TET_EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)], dtype=np.int64)


def _case_tables():
    """For each inside pattern (bit i: tet vertex i has f < 0) of a positively
    oriented tetrahedron: TRI (16, 3) tet-edge ids of the single triangle
    (-1 unused) and QUAD (16, 4) tet-edge ids of the quad (cycle order),
    oriented so that the face normal points to f > 0."""
    edge_id = {tuple(e): i for i, e in enumerate(TET_EDGES.tolist())}
    eid = lambda a, b: edge_id[(min(a, b), max(a, b))]
    even = [p for p in permutations(range(4))
            if sum(p[i] > p[j] for i in range(4) for j in range(i + 1, 4)) % 2 == 0]
    tri = np.full((16, 3), -1, dtype=np.int64)
    quad = np.full((16, 4), -1, dtype=np.int64)
    for code in range(1, 15):
        inside = [v for v in range(4) if code >> v & 1]
        if len(inside) in (1, 3):
            lone = inside[0] if len(inside) == 1 else next(v for v in range(4) if v not in inside)
            a, b, c, d = next(p for p in even if p[0] == lone)
            # (ab, ac, ad) faces away from a for an even permutation.
            tri[code] = (eid(a, b), eid(a, c), eid(a, d)) if len(inside) == 1 else (eid(a, b), eid(a, d), eid(a, c))
        else:
            a, b, c, d = next(p for p in even if set(p[:2]) == set(inside))
            quad[code] = (eid(a, c), eid(a, d), eid(b, d), eid(b, c))
    return tri, quad


TRI_TABLE, QUAD_TABLE = _case_tables()
_CORNER_BITS = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], dtype=np.int64)
_NEIGHBOURS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.int64)


# ---------------------------------------------------------------- lattice points
class Lattice:
    """Lattice points evaluated so far, by hashed key: key = i + nx (j + ny k)
    with (i, j, k) the point's integer coordinates from `origin`."""

    def __init__(self, fld: SlimField, h: float, max_points: int):
        lo, hi = fld.bounds()
        self.field, self.h = fld, float(h)
        self.origin = lo - 2 * self.h
        self.dims = np.ceil((hi - self.origin) / self.h).astype(np.int64) + 3
        if float(np.prod(self.dims.astype(np.float64))) > 2.0 ** 60:
            raise SlimInputError(f"resolution {h:g} is far too fine for a model of this size")
        self.max_points = int(max_points)
        self.reach = EXTEND_CELLS * self.h
        self.strides = np.array([1, self.dims[0], self.dims[0] * self.dims[1]], dtype=np.int64)
        self.corner_offsets = _CORNER_BITS @ self.strides  # (8,)
        self.neighbour_offsets = _NEIGHBOURS @ self.strides  # (27,)
        self.keys = np.zeros(0, np.int64)
        self.pos = np.zeros((0, 3))
        self.val = np.zeros(0)  # f, NaN outside all supports
        self.sign = np.zeros(0)  # -1 inside, +1 outside, 0 unknown (far from every support)

    def key_of(self, points: np.ndarray) -> np.ndarray:
        ijk = np.floor((points - self.origin) / self.h).astype(np.int64)
        return ijk @ self.strides

    def ijk_of(self, keys: np.ndarray) -> np.ndarray:
        i = keys % self.dims[0]
        j = (keys // self.dims[0]) % self.dims[1]
        return np.stack([i, j, keys // (self.dims[0] * self.dims[1])], axis=-1)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.keys, keys)

    def ensure(self, keys: np.ndarray) -> None:
        """Evaluate (and nudge) the lattice points of `keys` not seen yet."""
        keys = np.unique(keys)
        if len(self.keys):
            pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
            keys = keys[self.keys[pos] != keys]
        if keys.size == 0:
            return
        if len(self.keys) + len(keys) > self.max_points:
            raise SlimInputError(
                f"resolution {self.h:g} needs more than {self.max_points} lattice points: use a coarser resolution")
        pos, val = nudged_values(self.field, self.origin + self.ijk_of(keys) * self.h, self.h, self.reach)
        sign = np.where(val < 0, -1.0, 1.0)
        beyond = ~np.isfinite(val)
        if beyond.any():  # corners of surface cells are within h sqrt(3) of covered points
            sign[beyond] = self.field.sign_beyond(pos[beyond], 2 * self.h)
        at = np.searchsorted(self.keys, keys)
        self.keys = np.insert(self.keys, at, keys)
        self.pos = np.insert(self.pos, at, pos, axis=0)
        self.val = np.insert(self.val, at, val)
        self.sign = np.insert(self.sign, at, sign)


def nudged_values(fld: SlimField, points: np.ndarray, h: float, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """f (extended `reach` beyond the supports) at lattice points, after moving
    those within TAU h of the zero set to a signed distance of about TAU h
    (same side), along the gradient."""
    f = fld.evaluate_extended(points, reach).value
    side = np.where(f < 0, -1.0, 1.0)
    pos, val = points.copy(), f.copy()
    # |grad f| is about 1 near the zero set: a cheap first cut, then exact.
    idx = np.flatnonzero(np.abs(f) < 4 * TAU * h)
    g = fld.evaluate_extended(points[idx], reach, with_gradient=True).gradient
    gn = np.linalg.norm(g, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        near = (gn > 0) & (np.abs(f[idx]) < TAU * h * gn)
    idx, g, gn = idx[near], g[near], gn[near]
    if idx.size:
        n = g / gn[:, None]
        shift = side[idx] * TAU * h - f[idx] / gn  # |shift| <= TAU h
        moved = points[idx] + shift[:, None] * n
        fm = fld.evaluate_extended(moved, reach).value
        ok = np.isfinite(fm) & (np.sign(fm) == side[idx]) & (fm != 0)
        pos[idx[ok]] = moved[ok]
        val[idx[ok]] = fm[ok]
    # A value of exactly 0 counts as outside; keep it strictly positive.
    val[val == 0] = np.finfo(np.float64).tiny
    return pos, val
