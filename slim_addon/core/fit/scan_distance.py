"""How far a point on a candidate surface is from the scan, against what is
allowed there: a mesh is measured to its triangles, a point cloud to the
slabs its points imply (tangent plane bent by the local curvature, widened
by noise and the sampling's gaps).  The coverage test (coverage.py) asks
this of every zero-set sample."""

from __future__ import annotations

import numpy as np

from .constants import (
    BRIDGE_PROBE,
    COVERAGE_CANDIDATES,
    COVERAGE_FACTOR,
    COVERAGE_OFF,
    COVERAGE_ROUGHNESS,
    COVERAGE_SLOPE,
    COVERAGE_SPACING,
)
from .geometry import point_triangle_distance
from .preparation import FitData


def coverage_distance(data: FitData, x: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance from x to the scan, allowed distance) for samples x; the
    distance is inf beyond `reach`.  A mesh is measured to its triangles
    (the one-ring of the nearest vertex, then of the second nearest for
    samples still too far).  A point cloud is measured to its points by
    cloud_ratio, then _bridge_ratio (`allowed` is then 1).  Over-estimates
    are possible (never under-): they can only make the fitter more
    careful."""
    allowed = np.full(len(x), COVERAGE_FACTOR * data.tol)
    if data.faces is None:
        _, i = data.index.knn(x, COVERAGE_CANDIDATES, max_distance=reach)
        found = i[:, 0] >= 0
        ratio = cloud_ratio(data, x, i, i >= 0, data.spacing[np.where(found, i[:, 0], 0)])
        gap = np.flatnonzero(found & (ratio > 1.0))
        if gap.size:
            ratio[gap] = np.minimum(ratio[gap], _bridge_ratio(data, x[gap], i[gap, 0], reach))
        return ratio, np.ones(len(x))
    # Most samples have a vertex within the allowance: a cheap, short search.
    d, i = data.index.nearest(x, max_distance=float(allowed[0]), single_level=True)
    far = np.flatnonzero(i < 0)
    if far.size:
        d[far], i[far] = data.index.nearest(x[far], max_distance=reach)
        far = far[i[far] >= 0]
    if far.size:
        d[far] = ring_distance(data, x[far], i[far], d[far])
        still = far[d[far] > allowed[far]]
        if still.size:
            _, i2 = data.index.knn(x[still], 2, max_distance=reach)
            second = i2[:, 1] >= 0
            sub = still[second]
            d[sub] = np.minimum(d[sub], ring_distance(data, x[sub], i2[second, 1], d[sub]))
    d[d > reach] = np.inf
    return d, allowed


def _bridge_ratio(data: FitData, x, nearest, reach):
    """Point clouds: samples x in a gap of the sampling, `nearest` point
    on one side, judged by the sparser side.  Where the density drops,
    the last dense points have small spacings but the gap beyond them is
    as wide as the sparse part's: x passes when a point q lies beyond it
    (in a ball touching x, away from `nearest` along the surface) and x
    is within both points' slabs, along-allowance from the larger of
    their spacings.  Beyond an open rim no such q exists."""
    p, n = data.points[nearest], data.normals[nearest]
    q = x - p
    t = q - np.einsum("ij,ij->i", q, n)[:, None] * n
    length = np.linalg.norm(t, axis=1)
    out = np.full(len(x), np.inf)
    ok = length > 0
    if not ok.any():
        return out
    a = BRIDGE_PROBE * reach
    probe = x[ok] + a * t[ok] / length[ok, None]
    _, far = data.index.knn(probe, COVERAGE_CANDIDATES, max_distance=a)
    valid = far >= 0
    far = np.where(valid, far, 0)
    spacing = np.maximum(data.spacing[nearest[ok]][:, None], data.spacing[far])  # (M, k)
    pair = np.stack([np.broadcast_to(nearest[ok][:, None], far.shape), far], axis=-1)  # (M, k, 2)
    xs = x[ok]
    d = xs[:, None, None, :] - data.points[pair]
    off = np.einsum("mkji,mkji->mkj", d, data.normals[pair])
    along = np.sqrt(np.maximum(np.einsum("mkji,mkji->mkj", d, d) - off * off, 0.0))
    both = slab_ratio(data, off, along, spacing[..., None], pair).max(axis=-1)
    out[ok] = np.where(valid, both, np.inf).min(axis=1)
    return out


def ring_distance(data: FitData, x, vertex, bound):
    """min(bound, distance from x to the triangles around `vertex`)."""
    if data.rings is None:
        f = data.faces
        vf = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        order = np.argsort(vf, kind="stable")
        offsets = np.zeros(len(data.points) + 1, dtype=np.int64)
        np.cumsum(np.bincount(vf, minlength=len(data.points)), out=offsets[1:])
        data.rings = (offsets, np.tile(np.arange(len(f)), 3)[order])
    offsets, ring = data.rings
    out = bound.copy()
    counts = offsets[vertex + 1] - offsets[vertex]
    total = int(counts.sum())
    if total == 0:
        return out
    pos = np.repeat(offsets[vertex] - (np.cumsum(counts) - counts), counts) + np.arange(total)
    q = np.repeat(np.arange(len(x)), counts)
    tri = data.faces[ring[pos]]
    p = data.points
    np.minimum.at(out, q, point_triangle_distance(x[q], p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]))
    return out


def cloud_ratio(data: FitData, x: np.ndarray, pid: np.ndarray, valid: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Point clouds: per sample x (M, 3), the least over its candidate points
    pid (M, k) of slab_ratio (`spacing` (M,): the along allowance's)."""
    q = x[:, None, :] - data.points[pid]
    off = np.einsum("mki,mki->mk", q, data.normals[pid])
    along = np.sqrt(np.maximum(np.einsum("mki,mki->mk", q, q) - off * off, 0.0))
    return np.where(valid, slab_ratio(data, off, along, spacing[:, None], pid), np.inf).min(axis=-1)


def slab_ratio(data: FitData, off, along, spacing, pid):
    """How far a sample is from the surface a data point implies, over the
    allowance (> 1: invented surface): `along` its distance within the
    point's tangent plane, `off` its signed height over it.  Along, a zero
    set may bridge the gaps of the sampling (1.5 tol + COVERAGE_SPACING x
    `spacing`).  Off, the surface bends away from the tangent plane by
    about bend x along^2 (the point's mean normal curvature, from its
    neighbours' normals); the sample may miss that by COVERAGE_OFF tol,
    plus COVERAGE_ROUGHNESS x the points' scatter (noise), plus
    COVERAGE_SLOPE x along (the normal's error), plus the curvature's
    spread around the point x along^2 (a cylinder bends one way only).
    A sheet that leaves the slab of the points (a flap curling off a noisy
    fit at its support's rim) is invented surface, however close it is
    to some point."""
    a2 = along * along
    miss = np.abs(off - data.bend[pid] * a2)
    off_allowed = (COVERAGE_OFF * data.tol + COVERAGE_ROUGHNESS * data.roughness[pid] + COVERAGE_SLOPE * along
                   + data.bend_spread[pid] * a2)
    return np.maximum(along / (COVERAGE_FACTOR * data.tol + COVERAGE_SPACING * spacing), miss / off_allowed)
