"""Closest-point distances between primitives, rows paired and vectorised:
point to segment (squared) and point to triangle."""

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


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)
