"""Spheres against points and segments (the fit's supports against its
points, a mesh's triangles' edges): `SphereIndex` buckets spheres by radius
class into spatial.py's hashed grids; `spheres_holding` asks a PointIndex
instead, cheaper for many spheres of many sizes."""

from __future__ import annotations

import numpy as np

from .geometry import segment_point_d2
from .spatial import PointIndex, _concat, _Grid


def spheres_holding(points: np.ndarray, centers: np.ndarray, radii) -> tuple[np.ndarray, np.ndarray]:
    """(point ids, sphere ids) of every point inside each sphere (closed
    balls), unordered: the pairs SphereIndex.point_pairs(points, sort=False)
    finds, but by indexing the points and asking each sphere for the
    points within its radius (PointIndex.radius_query).  Cheaper when the
    spheres are many and of many sizes (a fit's leaves against its points):
    the point grid is built once, where SphereIndex looks every point up
    once per class of sphere sizes."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0 or len(c) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    offsets, pid = PointIndex(p).radius_query(c, radii)
    return pid, np.repeat(np.arange(len(c)), np.diff(offsets))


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

    def segment_pairs(self, a: np.ndarray, b: np.ndarray, pad: float = 0.0,
                      sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(segment ids, sphere ids), sorted by segment (then sphere; unless
        not `sort`), of every sphere whose ball (radius + pad) meets segment
        a[i]-b[i]."""
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3)
        return self._pairs(a, b, pad, sort)

    def point_pairs(self, points: np.ndarray, pad: float = 0.0, sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(point ids, sphere ids), sorted by point (then sphere; unless not
        `sort`), of every sphere (radius + pad) containing each point."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return self._pairs(p, None, pad, sort)

    def _pairs(self, a: np.ndarray, b: np.ndarray | None, pad: float, sort: bool):
        """segment_pairs; b None: points (segments of length 0, measured
        as points: the same squared distances, fewer operations)."""
        mid = a if b is None else 0.5 * (a + b)
        half = np.zeros(len(a)) if b is None else 0.5 * np.linalg.norm(b - a, axis=1)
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
                    c = np.take(self.centers, sph, axis=0)
                    if b is None:
                        d = np.take(a, sid, axis=0) - c
                        d2 = np.einsum("ij,ij->i", d, d)
                    else:
                        d2 = segment_point_d2(np.take(a, sid, axis=0), np.take(b, sid, axis=0), c)
                    keep = d2 <= (self.radii[sph] + pad) ** 2
                    seg_out.append(sid[keep]), sph_out.append(sph[keep])
        seg = _concat(seg_out, np.int64)
        sph = _concat(sph_out, np.int64)
        if not sort:
            return seg, sph
        order = np.lexsort((sph, seg))
        return seg[order], sph[order]
