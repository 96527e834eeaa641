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
    MESH_SAG,
    MESH_SAG_MAX,
    MESH_SAG_MAX_TURN,
    RING_PAIRS,
)
from .geometry import TriangleTable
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
    # One search to `reach` (it starts at the finest grid level, where
    # nearly every sample's nearest vertex is found).
    d, i = data.index.nearest(x, max_distance=reach)
    far = np.flatnonzero((i >= 0) & (d > allowed))
    if far.size:
        cap = float(allowed[0])  # only within-or-not matters: skip exact distances above it
        d[far] = ring_distance(data, x[far], i[far], d[far], cap)
        still = far[d[far] > allowed[far]]
        if still.size:
            _, i2 = data.index.knn(x[still], 2, max_distance=reach)
            second = i2[:, 1] >= 0
            sub = still[second]
            d[sub] = np.minimum(d[sub], ring_distance(data, x[sub], i2[second, 1], d[sub], cap))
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


def ring_distance(data: FitData, x, vertex, bound, cap: float = np.inf):
    """min(bound, distance from x to the triangles around `vertex`, less
    each triangle's sag).  With a finite `cap` only whether a result is
    within cap is exact: a result above cap only says "farther than cap"
    (a lower bound of it, or bound), and one within cap may lie below the
    exact distance (a triangle the sample projects into within cap settles
    it; its other triangles keep their planes' distances, lower bounds).

    A triangle's sag (face_sag) is how far a smooth surface through its
    corners may bow off its flat face: the data is the smooth surface the
    corners sample, not the facets, so on a coarse mesh a fit that follows
    its vertices is not "off the data" between them."""
    if data.rings is None:
        f = data.faces
        vf = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        order = np.argsort(vf, kind="stable")
        offsets = np.zeros(len(data.points) + 1, dtype=np.int64)
        np.cumsum(np.bincount(vf, minlength=len(data.points)), out=offsets[1:])
        data.rings = (offsets, np.tile(np.arange(len(f)), 3)[order], TriangleTable(data.points, f),
                      face_sag(data.points, data.normals, f, data.boundary_vertices(), data.tol))
    offsets, ring, _, _ = data.rings
    out = bound.copy()
    counts = offsets[vertex + 1] - offsets[vertex]
    # Chunks of about RING_PAIRS (sample, triangle) pairs keep the
    # temporaries in cache.
    csum = np.cumsum(counts)
    bounds = np.searchsorted(csum, np.arange(RING_PAIRS, int(csum[-1]) if len(csum) else 0, RING_PAIRS), "right")
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(x)]):
        if hi > lo:
            out[lo:hi] = _ring_chunk(data, x[lo:hi], vertex[lo:hi], out[lo:hi], counts[lo:hi], cap)
    return out


def _ring_chunk(data: FitData, x, vertex, out, counts, cap: float):
    offsets, ring, table, sag = data.rings
    total = int(counts.sum())
    if total == 0:
        return out
    first = np.cumsum(counts) - counts
    pos = np.repeat(offsets[vertex] - first, counts) + np.arange(total)
    tri = ring[pos]
    s = sag[tri]
    sample = np.repeat(np.arange(len(x)), counts)
    ap, inside, plane = table.plane(np.take(x, sample, axis=0), tri)
    d = np.maximum(plane - s, 0.0)  # exact inside, a lower bound elsewhere
    edge = ~inside & (plane <= cap + s)
    if np.isfinite(cap):
        # A sample projecting into a ring triangle within cap is within cap:
        # its other triangles' edges need not be measured.
        settled = np.zeros(len(x), dtype=bool)
        settled[sample[inside & (d <= cap)]] = True
        edge &= ~settled[sample]
    e = np.flatnonzero(edge)
    if e.size:
        d[e] = np.maximum(table.edge_distance(ap[e], tri[e]) - s[e], 0.0)
    # Each sample's pairs are one run: reduce runs, no scattered minimum.at.
    has = np.flatnonzero(counts)
    out[has] = np.minimum(out[has], np.minimum.reduceat(d, first[has]))
    return out


def face_sag(points: np.ndarray, normals: np.ndarray, faces: np.ndarray, border: np.ndarray,
             tol: float) -> np.ndarray:
    """Per triangle: how far a smooth surface through its corners, with the
    corners' normals, bows off the flat face: over its edges, the most
    MESH_SAG x edge length x the angle between its ends' normals (a
    circular arc's sagitta: L^2 k / 8 with the turn L k between its ends),
    at most MESH_SAG_MAX tolerances.  Zero on triangles touching a border
    or hole (`border` vertices): there a surface bowing off the data is the
    start of a flap over the hole."""
    out = np.zeros(len(faces))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        i, j = faces[:, a], faces[:, b]
        length = np.linalg.norm(points[j] - points[i], axis=1)
        cos = np.clip(np.einsum("ij,ij->i", normals[i], normals[j]), -1.0, 1.0)
        turn = np.minimum(np.arccos(cos), MESH_SAG_MAX_TURN)
        out = np.maximum(out, MESH_SAG * length * turn)
    out = np.minimum(out, MESH_SAG_MAX * tol)
    if border.size:
        at_border = np.zeros(len(points), dtype=bool)
        at_border[border] = True
        out[np.any(at_border[faces], axis=1)] = 0.0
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
