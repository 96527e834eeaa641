"""Closest-point distances between primitives, rows paired and vectorised:
point to segment (squared) and point to triangle; TriangleTable for many
queries against one mesh's triangles (per-triangle terms computed once)."""

from __future__ import annotations

import numpy as np


def segment_point_d2(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Squared distance from points p to segments a-b (rows paired)."""
    ab = b - a
    l2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(l2 > 0, l2, 1.0)
    t = np.clip(np.where(l2 > 0, t, 0.0), 0.0, 1.0)
    d = a + t[:, None] * ab - p
    return np.einsum("ij,ij->i", d, d)


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Euclidean distance from points p to triangles (a, b, c), rows paired:
    to the plane where p projects inside the triangle, else to the nearest
    edge (degenerate triangles fall back to their edges)."""
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (p, a, b, c))
    ab, ac = b - a, c - a
    nrm = np.cross(ab, ac)
    n2 = _dot(nrm, nrm)
    ap = p - a
    # Barycentric signs of the projection: each sub-triangle's orientation.
    s_c = _dot(np.cross(ab, ap), nrm)
    s_b = _dot(np.cross(ap, ac), nrm)
    s_a = n2 - s_b - s_c
    inside = (s_a >= 0) & (s_b >= 0) & (s_c >= 0) & (n2 > 0)
    out = np.empty(len(p))
    k = np.flatnonzero(inside)
    out[k] = np.abs(_dot(ap[k], nrm[k])) / np.sqrt(n2[k])
    e = np.flatnonzero(~inside)
    if e.size:
        pe, ae, be, ce = p[e], a[e], b[e], c[e]
        d2 = np.minimum(np.minimum(segment_point_d2(ae, be, pe), segment_point_d2(be, ce, pe)),
                        segment_point_d2(ce, ae, pe))
        out[e] = np.sqrt(d2)
    return out


class TriangleTable:
    """One mesh's triangles with what point_triangle_distance derives from
    them precomputed: the coverage test asks for the distance of ~10^6
    samples to ~6 triangles each, the same triangles again and again.
    distance(p, tri) is point_triangle_distance to the triangles `tri`
    (to rounding); with `cap`, distances above it are only bounded below
    (> cap), which skips the edge terms of most pairs."""

    def __init__(self, points: np.ndarray, faces: np.ndarray):
        v = np.asarray(points, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        ab, ac = b - a, c - a
        nrm = np.cross(ab, ac)
        n2 = _dot(nrm, nrm)
        flat = ~(n2 > 0)
        unit = nrm / np.sqrt(np.where(flat, 1.0, n2))[:, None]  # zero for a degenerate triangle
        self.a = a
        # (ab x ap) . n = ap . (n x ab) and (ap x ac) . n = ap . (ac x n):
        # the barycentric signs and the height are dot products with fixed
        # vectors, one small matrix per triangle.
        self.frame = np.ascontiguousarray(np.stack([np.cross(nrm, ab), np.cross(ac, nrm), unit], axis=1))
        self.n2 = np.where(flat, -1.0, n2)  # a degenerate triangle is never "inside"
        self.edges = np.ascontiguousarray(np.stack([ab, ac], axis=1))
        self.inv = np.stack([_inverse_length2(ab), _inverse_length2(c - b), _inverse_length2(ac)], axis=1)

    def distance(self, p: np.ndarray, tri: np.ndarray, cap: float = np.inf) -> np.ndarray:
        """Distance from points p (M, 3) to triangles tri (M,), rows paired."""
        ap, inside, out = self.plane(p, tri)
        e = np.flatnonzero(~inside & (out <= cap))
        if e.size:
            out[e] = self.edge_distance(ap[e], tri[e])
        return out

    def plane(self, p: np.ndarray, tri: np.ndarray):
        """The cheap half of distance(): (p - a (M, 3), inside (M,), the
        distance to each triangle's plane (M,)), which is the distance
        where p projects inside its triangle and a lower bound elsewhere."""
        ap = p - np.take(self.a, tri, axis=0)  # take: row gathers ~2x faster than indexing
        s = np.einsum("mj,mkj->mk", ap, np.take(self.frame, tri, axis=0))
        inside = (s[:, 0] >= 0) & (s[:, 1] >= 0) & (s[:, 0] + s[:, 1] <= self.n2[tri])
        return ap, inside, np.abs(s[:, 2])

    def edge_distance(self, ap: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """The other half: distance from a + ap to the nearest edge of each
        triangle tri (the distance wherever plane() says not inside)."""
        te, inv = np.take(self.edges, tri, axis=0), np.take(self.inv, tri, axis=0)
        ab, ac = te[:, 0], te[:, 1]
        d2 = np.minimum(np.minimum(_edge_d2(ap, ab, inv[:, 0]), _edge_d2(ap - ab, ac - ab, inv[:, 1])),
                        _edge_d2(ap, ac, inv[:, 2]))
        return np.sqrt(d2)


def _inverse_length2(e: np.ndarray) -> np.ndarray:
    l2 = _dot(e, e)
    return np.where(l2 > 0, 1.0 / np.where(l2 > 0, l2, 1.0), 0.0)


def _edge_d2(ap: np.ndarray, ab: np.ndarray, inv_l2: np.ndarray) -> np.ndarray:
    """Squared distance from a + ap to the segment a, a + ab (1 / |ab|^2
    given; 0 for a point-like edge)."""
    t = np.clip(_dot(ap, ab) * inv_l2, 0.0, 1.0)
    d = ap - t[:, None] * ab
    return _dot(d, d)


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)
