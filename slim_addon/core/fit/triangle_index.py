"""Distance from points to a triangle mesh: `TriangleIndex`, pruning
triangles with the spatial indexes (nearest vertex bound, bounding spheres)."""

from __future__ import annotations

import numpy as np

from .geometry import TriangleTable
from .sphere_index import SphereIndex
from .spatial import PointIndex


class TriangleIndex:
    """Distance from points to a triangle mesh, looking at most `reach` far.

    The nearest vertex bounds each query's distance from above, so only
    triangles whose bounding sphere comes that close are tested; queries are
    grouped by that bound (factor-2 classes) to keep the candidate lists short."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        tri = self.vertices[self.faces]
        self.center = tri.mean(axis=1)
        self.radius = np.linalg.norm(tri - self.center[:, None, :], axis=2).max(axis=1) if len(tri) else np.zeros(0)
        self.spheres = SphereIndex(self.center, self.radius)
        used = np.unique(self.faces)
        self._used = used
        self._vertex_index = PointIndex(self.vertices[used]) if used.size else None
        self._table: TriangleTable | None = None

    @property
    def table(self) -> TriangleTable:
        """The triangles' precomputed terms (geometry.TriangleTable), built on first use."""
        if self._table is None:
            self._table = TriangleTable(self.vertices, self.faces)
        return self._table

    def distance(self, points: np.ndarray, reach: float) -> np.ndarray:
        """(Q,) distance to the mesh; inf where it is farther than reach."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        if len(p) == 0 or len(self.faces) == 0:
            return out
        # A point within `reach` of a triangle is within reach + its diameter of a vertex.
        vmax = reach + 2.0 * float(self.radius.max())
        bound, _ = self._vertex_index.nearest(p, max_distance=vmax)
        pad = np.minimum(bound, reach)
        live = np.flatnonzero(np.isfinite(bound))
        if live.size == 0:
            return out
        unit = max(float(np.median(self.radius)), 1e-300)
        klass = np.ceil(np.log2(np.maximum(pad[live] / unit, 1.0))).astype(np.int64)
        for k in np.unique(klass):
            group = live[klass == k]
            step = 200_000
            for lo in range(0, group.size, step):
                g = group[lo:lo + step]
                # The class's upper pad (not the group's largest) repeats from
                # call to call, so the sphere grids built for it are reused.
                pid, tid = self.spheres.point_pairs(p[g], pad=min(unit * 2.0 ** int(k) * (1 + 1e-9), reach),
                                                    sort=False)
                # A triangle farther than the query's own pad cannot lower
                # its answer (bound or beyond reach): drop it, and measure
                # the rest capped there (edges only where the plane is near).
                q = g[pid]
                cap = pad[q]
                d = np.take(p, q, axis=0) - np.take(self.center, tid, axis=0)
                near = np.einsum("ij,ij->i", d, d) <= (self.radius[tid] + cap) ** 2
                q, tid, cap = q[near], tid[near], cap[near]
                if q.size:
                    np.minimum.at(out, q, self.table.distance(np.take(p, q, axis=0), tid, cap))
        out = np.minimum(out, bound)  # a vertex is on the mesh too
        out[out > reach] = np.inf
        return out
