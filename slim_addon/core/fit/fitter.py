"""Fit a SLIM model to a scan: hierarchical, sparse, low-degree, error-driven.

In the spirit of MPU (Ohtake et al. 2003) and SLIM (Ohtake et al. 2005):

1. Clean and normalize: outlier clusters dropped, the box centred and scaled
   to a unit diagonal (so a 1e6 offset costs no precision), normals estimated
   (PCA + propagation) where the scan has none or they disagree.
2. An octree over the points, implicit in their Morton order: every cell at
   every level is a contiguous run of the sorted points.  Each cell with
   points gets a node: centre = the centroid of its points, support radius =
   1.25 x the farthest of them (at least half the cell), grown by 1.25x until
   the sphere holds enough points.
3. Each node fits degree 1, 2 and 3 polynomials to all points inside its
   sphere, in float64 and in the node's radius-scaled local frame
   (u = (x - c) / r, polynomial.py order), by least squares on
       g(u_i) = 0,   grad g(u_i) = n_i (weight NORMAL_WEIGHT),
       n_i^T Hess g(u_i) n_i = 0 (weight CURVATURE_WEIGHT: a signed distance
       has no curvature along its gradient; this keeps second sheets away),
   with a small ridge on the non-linear terms, solved by a truncated
   eigen-decomposition of the normal equations (relative cut-off), so
   near-degenerate neighbourhoods get a lower-degree answer instead of
   exploding coefficients.  Then g is scaled so |grad g| ~ 1 on its points:
   g is about a signed distance in local units, g < 0 inside.
4. Error per node, in model units: the first-order distance from each of
   its points to the zero set along the point's normal, |g| / (grad g . n)
   * r (>= the Taubin distance |g| / |grad g| * r; it is what a renderer's
   ray through the point meets; grad g turning away from n is a failure).
   Its max goes to model.errors, the leaves' RMS Taubin error to the
   metadata.  The lowest degree within tolerance whose zero set also stays
   on the data (zero-set samples checked against the scan) makes the node a
   leaf; otherwise it is subdivided and keeps its best fit as an internal
   node (LOD uses it).  A leaf that cannot split (too few points) and still
   misses the tolerance is refitted on smaller supports, down to the
   tangent plane of a single point.
5. Leaves that still draw surface where there is no data (open boundaries,
   holes, for point clouds also sheets that leave the slab of the points)
   are shrunk until they do not; leaves at a mesh's holes and borders also
   have their zero set's rim curve sampled every 2 tolerances.

Everything is batched: one Python loop per octree level and per bucket of
nodes of similar size; no per-point or per-node loops.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from ..errors import SlimCancelled, SlimInputError
from ..model import SlimModel
from .normals import DEFAULT_K, estimate_normals, orient_normals
from ..model.polynomial import MONOMIAL_DEGREE, N_COEFFS, N_MONOMIALS, monomial_basis, monomial_gradient_basis
from ..formats.scan_io import Scan, scan_from_arrays
from .spatial import PointIndex, SphereIndex, point_triangle_distance

ProgressFn = Callable[[float, str], object]

NORMAL_WEIGHT = 0.1
CURVATURE_WEIGHT = 0.03
RIDGE = 1e-4  # times the mean squared monomial, on non-linear terms
TRUNCATION = 1e-10  # eigenvalues below this x the largest are dropped
RADIUS_FACTOR = 1.25
MIN_CELL_RADIUS = 0.5  # times the cell size
GROWTH = 1.25
MAX_GROWTH_STEPS = 12
MIN_POINTS = {1: 3, 2: 8, 3: 16}
SPHERE_MIN_POINTS = 8
MAX_FIT_POINTS = 3000  # larger neighbourhoods are subsampled for the fit
BUCKET_PAIRS = 150_000
MORTON_DEPTH = 20
COVERAGE_FACTOR = 1.5  # zero-set samples must lie within this x tolerance of the data
COVERAGE_SPACING = 1.0  # ... plus this x the local point spacing (8th neighbour; point clouds)
# Point clouds (_slab_ratio): a sample may lie off the surface a nearby point implies by this x tolerance ...
COVERAGE_OFF = 2.0
COVERAGE_SLOPE = 0.1  # ... + this x its distance along it (the normal's error) ...
COVERAGE_ROUGHNESS = 0.5  # ... + this x the scatter of the point's neighbours off that surface (noise)
COVERAGE_CANDIDATES = 4  # nearest points a cloud's coverage sample is compared with


@dataclass
class FitOptions:
    tolerance: float = 1e-3
    relative: bool = True  # tolerance as a fraction of the bounding-box diagonal
    max_degree: int = 3
    max_level: int | None = None  # None: deep enough for the tolerance
    min_points: int = SPHERE_MIN_POINTS
    normal_weight: float = NORMAL_WEIGHT
    curvature_weight: float = CURVATURE_WEIGHT
    coverage: bool = True  # keep surface near the data (subdivide / shrink otherwise)
    remove_outliers: bool = True

    def check(self) -> "FitOptions":
        if not (isinstance(self.tolerance, (int, float)) and math.isfinite(self.tolerance) and self.tolerance > 0):
            raise SlimInputError(f"tolerance must be a finite number > 0, got {self.tolerance!r}")
        if self.relative and self.tolerance >= 0.5:
            raise SlimInputError(f"a relative tolerance must be < 0.5 of the diagonal, got {self.tolerance}")
        if self.max_degree not in (1, 2, 3):
            raise SlimInputError(f"max degree must be 1, 2 or 3, got {self.max_degree!r}")
        if self.max_level is not None and not (0 <= int(self.max_level) <= MORTON_DEPTH):
            raise SlimInputError(f"max level must be 0..{MORTON_DEPTH}, got {self.max_level!r}")
        if int(self.min_points) < 3:
            raise SlimInputError(f"min points must be >= 3, got {self.min_points!r}")
        return self


# ======================================================================== API
def fit_scan(scan: Scan, options: FitOptions | None = None, progress: ProgressFn | None = None) -> SlimModel:
    """Fit a model to a cleaned Scan (scan_io.load_scan / scan_from_arrays)."""
    options = (options or FitOptions()).check()
    report = _Progress(progress)
    t0 = time.perf_counter()
    data = _prepare(scan, options, report)
    tree = _Octree(data, options, report)
    nodes = tree.run()
    if options.coverage:
        nodes = _repair_coverage(data, nodes, options, report, tree.order)
    model = _assemble(data, nodes, options)
    model.metadata["fit"]["seconds"] = round(time.perf_counter() - t0, 3)
    report(1.0, f"fitted {model.node_count} nodes ({int(model.is_leaf.sum())} leaves)")
    return model


def fit_points(points, normals=None, faces=None, options: FitOptions | None = None,
               progress: ProgressFn | None = None, **kw) -> SlimModel:
    """Fit raw arrays; keyword arguments override FitOptions fields."""
    try:
        if options is None:
            options = FitOptions(**kw)
        elif kw:
            options = FitOptions(**{**asdict(options), **kw})
    except TypeError as exc:
        raise SlimInputError(f"bad fit option: {exc}") from None
    return fit_scan(scan_from_arrays(points, normals, faces), options, progress)


def tolerance_for(options: FitOptions, diagonal: float) -> float:
    """The absolute tolerance (model units) the options ask for."""
    return options.tolerance * diagonal if options.relative else float(options.tolerance)


# ================================================================== progress
class _Progress:
    def __init__(self, callback: ProgressFn | None):
        self.callback = callback

    def __call__(self, fraction: float, message: str) -> None:
        if self.callback is None:
            return
        if self.callback(float(min(max(fraction, 0.0), 1.0)), message) is False:
            raise SlimCancelled("fit cancelled")


# ================================================================== the data
@dataclass
class _Data:
    points: np.ndarray  # normalized: centred, unit diagonal
    normals: np.ndarray
    faces: np.ndarray | None
    spacing: np.ndarray  # (N,) local point spacing
    index: PointIndex
    tol: float  # normalized tolerance
    scale: float  # model units per normalized unit
    offset: np.ndarray
    diag: float  # model units
    oriented: bool
    bend: np.ndarray | None = None  # (N,) clouds: height over the tangent plane / along^2 (_bending)
    bend_spread: np.ndarray | None = None  # (N,) ... and how much it varies around the point
    roughness: np.ndarray | None = None  # (N,) ... and how far its neighbours scatter off it (noise)
    info: dict = field(default_factory=dict)
    _rings: tuple | None = None

    def coverage_distance(self, x: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """(distance from x to the scan, allowed distance) for samples x; the
        distance is inf beyond `reach`.  A mesh is measured to its triangles
        (the one-ring of the nearest vertex, then of the second nearest for
        samples still too far).  A point cloud is measured to its points by
        cloud_ratio, then _bridge_ratio (`allowed` is then 1).  Over-estimates
        are possible (never under-): they can only make the fitter more
        careful."""
        allowed = np.full(len(x), COVERAGE_FACTOR * self.tol)
        if self.faces is None:
            _, i = self.index.knn(x, COVERAGE_CANDIDATES, max_distance=reach)
            found = i[:, 0] >= 0
            ratio = cloud_ratio(self, x, i, i >= 0, self.spacing[np.where(found, i[:, 0], 0)])
            gap = np.flatnonzero(found & (ratio > 1.0))
            if gap.size:
                ratio[gap] = np.minimum(ratio[gap], self._bridge_ratio(x[gap], i[gap, 0], reach))
            return ratio, np.ones(len(x))
        # Most samples have a vertex within the allowance: a cheap, short search.
        d, i = self.index.nearest(x, max_distance=float(allowed[0]), single_level=True)
        far = np.flatnonzero(i < 0)
        if far.size:
            d[far], i[far] = self.index.nearest(x[far], max_distance=reach)
            far = far[i[far] >= 0]
        if far.size:
            d[far] = self._ring_distance(x[far], i[far], d[far])
            still = far[d[far] > allowed[far]]
            if still.size:
                _, i2 = self.index.knn(x[still], 2, max_distance=reach)
                second = i2[:, 1] >= 0
                sub = still[second]
                d[sub] = np.minimum(d[sub], self._ring_distance(x[sub], i2[second, 1], d[sub]))
        d[d > reach] = np.inf
        return d, allowed

    def _bridge_ratio(self, x, nearest, reach):
        """Point clouds: samples x in a gap of the sampling, `nearest` point
        on one side, judged by the sparser side.  Where the density drops,
        the last dense points have small spacings but the gap beyond them is
        as wide as the sparse part's: x passes when a point q lies beyond it
        (in a ball touching x, away from `nearest` along the surface) and x
        is within both points' slabs, along-allowance from the larger of
        their spacings.  Beyond an open rim no such q exists."""
        p, n = self.points[nearest], self.normals[nearest]
        q = x - p
        t = q - np.einsum("ij,ij->i", q, n)[:, None] * n
        length = np.linalg.norm(t, axis=1)
        out = np.full(len(x), np.inf)
        ok = length > 0
        if not ok.any():
            return out
        a = 0.5 * reach
        probe = x[ok] + a * t[ok] / length[ok, None]
        _, far = self.index.knn(probe, COVERAGE_CANDIDATES, max_distance=a)
        valid = far >= 0
        far = np.where(valid, far, 0)
        spacing = np.maximum(self.spacing[nearest[ok]][:, None], self.spacing[far])  # (M, k)
        pair = np.stack([np.broadcast_to(nearest[ok][:, None], far.shape), far], axis=-1)  # (M, k, 2)
        xs = x[ok]
        d = xs[:, None, None, :] - self.points[pair]
        off = np.einsum("mkji,mkji->mkj", d, self.normals[pair])
        along = np.sqrt(np.maximum(np.einsum("mkji,mkji->mkj", d, d) - off * off, 0.0))
        both = _slab_ratio(self, off, along, spacing[..., None], pair).max(axis=-1)
        out[ok] = np.where(valid, both, np.inf).min(axis=1)
        return out

    def boundary_vertices(self) -> np.ndarray:
        """A mesh's vertices on edges that only one triangle uses (the rims
        of its holes and open borders); empty for a point cloud."""
        if self.faces is None or len(self.faces) == 0:
            return np.zeros(0, dtype=np.int64)
        f = self.faces
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        key = edges[:, 0] * np.int64(len(self.points)) + edges[:, 1]
        uniq, counts = np.unique(key, return_counts=True)
        single = uniq[counts == 1]
        return np.unique(np.concatenate([single // len(self.points), single % len(self.points)]))

    def _ring_distance(self, x, vertex, bound):
        """min(bound, distance from x to the triangles around `vertex`)."""
        if self._rings is None:
            f = self.faces
            vf = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
            order = np.argsort(vf, kind="stable")
            offsets = np.zeros(len(self.points) + 1, dtype=np.int64)
            np.cumsum(np.bincount(vf, minlength=len(self.points)), out=offsets[1:])
            self._rings = (offsets, np.tile(np.arange(len(f)), 3)[order])
        offsets, ring = self._rings
        out = bound.copy()
        counts = offsets[vertex + 1] - offsets[vertex]
        total = int(counts.sum())
        if total == 0:
            return out
        pos = np.repeat(offsets[vertex] - (np.cumsum(counts) - counts), counts) + np.arange(total)
        q = np.repeat(np.arange(len(x)), counts)
        tri = self.faces[ring[pos]]
        p = self.points
        np.minimum.at(out, q, point_triangle_distance(x[q], p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]))
        return out


def _prepare(scan: Scan, options: FitOptions, report: _Progress) -> _Data:
    report(0.0, "preparing points")
    pts = scan.points
    info: dict = {"input_points": int(len(pts)), "dropped": dict(scan.dropped), "source": scan.source}
    if len(pts) < 3:
        raise SlimInputError(f"{scan.source}: {len(pts)} distinct point(s); a surface needs at least 3")
    normals = scan.normals
    faces = scan.faces
    k = min(DEFAULT_K + 1, len(pts))
    index = PointIndex(pts)
    dist, nbrs = index.knn(pts, k)
    if options.remove_outliers and len(pts) >= 50:
        keep = _inliers(dist, nbrs)
        if not keep.all():
            info["dropped"]["outliers"] = int((~keep).sum())
            if faces is not None:
                faces = faces[np.all(keep[faces], axis=1)]
                faces = (np.cumsum(keep) - 1)[faces] if len(faces) else None
            pts = pts[keep]
            normals = None if normals is None else normals[keep]
            index = PointIndex(pts)
            dist, nbrs = index.knn(pts, k)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    if not diag > 0:
        raise SlimInputError(f"{scan.source}: all points coincide")
    p = (pts - centre) / diag
    _check_spread(p, scan.source)
    tol_abs = tolerance_for(options, diag)
    tol = tol_abs / diag
    if tol >= 0.5:
        raise SlimInputError(f"tolerance {tol_abs:g} is not smaller than half the scan's diagonal ({diag:g})")
    # Neighbours do not change under the normalization; distances scale.
    index = PointIndex(p)
    dist = dist / diag
    report(0.02, "neighbourhoods")
    spacing = dist[:, min(8, k - 1)]
    estimated = False
    oriented = True
    if normals is None:
        report(0.04, "estimating normals")
        normals, _ = estimate_normals(p, neighbours=nbrs)
        normals, components = orient_normals(p, normals, neighbours=nbrs)
        estimated = True
        info["normal_components"] = int(components)
        # A guessed global sign cannot be trusted for culling.
        oriented = False
    elif faces is None and _disagreement(normals, nbrs) > 0.02:
        # Given but partly flipped normals: make them consistent, keeping
        # the sign most of the file's normals have.
        fixed, components = orient_normals(p, normals, neighbours=nbrs)
        if np.sum(np.einsum("ij,ij->i", fixed, normals)) < 0:
            fixed = -fixed
        info["normals_reoriented"] = int(np.sum(np.einsum("ij,ij->i", fixed, normals) < 0))
        normals = fixed
    if not estimated and faces is None:
        # Nearly every normal pointing at the middle: the file has them inside out.
        inward = np.mean(np.einsum("ij,ij->i", normals, p - p.mean(axis=0)) < 0)
        if inward > 0.9:
            normals = -normals
            info["normals_flipped"] = True
    info["normals"] = "estimated" if estimated else "given"
    bend, spread, rough = (None, None, None) if faces is not None else _bending(p, normals, nbrs)
    return _Data(p, normals, faces, spacing, index, tol, diag, centre, diag, oriented, bend, spread, rough, info)


BEND_NEIGHBOURS = 8


def _bending(p: np.ndarray, normals: np.ndarray, nbrs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point of a cloud: the surface's height over its tangent plane is
    about bend x along^2, give or take spread x along^2, and its neighbours
    scatter off that by `rough` (RMS; noise).  From the normal curvature
    towards each of its nearest neighbours q,
    k_q = (n_q - n_p) . (q - p) / |q - p|^2 (n_q turned to agree with n_p):
    bend = -mean(k_q) / 2, spread = max |k_q - mean| / 2."""
    j = nbrs[:, 1:BEND_NEIGHBOURS + 1]
    ok = j >= 0
    j = np.where(ok, j, 0)
    dq = p[j] - p[:, None, :]
    nq = normals[j]
    nq = np.where((np.einsum("ikj,ij->ik", nq, normals) < 0)[..., None], -nq, nq)
    d2 = np.einsum("ikj,ikj->ik", dq, dq)
    ok &= d2 > 0
    k = np.einsum("ikj,ikj->ik", nq - normals[:, None, :], dq) / np.where(ok, d2, 1.0)
    count = np.maximum(ok.sum(axis=1), 1)
    mean = np.where(ok, k, 0.0).sum(axis=1) / count
    spread = np.where(ok, np.abs(k - mean[:, None]), 0.0).max(axis=1)
    bend = -0.5 * mean
    # Roughness: the neighbours' RMS height off the bent surface (noise).
    h = np.einsum("ikj,ij->ik", dq, normals)
    a2 = d2 - h * h
    rough = np.sqrt(np.where(ok, (h - bend[:, None] * a2) ** 2, 0.0).sum(axis=1) / count)
    return bend, 0.5 * spread, rough


def _inliers(dist: np.ndarray, nbrs: np.ndarray) -> np.ndarray:
    """Drop small clusters far from everything else: components of the
    8-nearest-neighbour graph cut at 10x the median 8th-neighbour distance
    that hold fewer than max(5, 0.1%) of the points."""
    from .normals import connected_components

    n = len(dist)
    k = min(9, dist.shape[1])
    cut = 10.0 * float(np.median(dist[:, k - 1]))
    src = np.repeat(np.arange(n), k - 1)
    dst = nbrs[:, 1:k].ravel()
    ok = (dst >= 0) & (dist[:, 1:k].ravel() <= cut)
    label = connected_components(n, src[ok], dst[ok])
    _, inverse, counts = np.unique(label, return_inverse=True, return_counts=True)
    small = counts[inverse] < max(5, int(0.001 * n))
    if small.all():
        return np.ones(n, dtype=bool)
    return ~small


def _check_spread(p: np.ndarray, source: str) -> None:
    """A surface needs points that span two dimensions."""
    cov = np.cov(p.T)
    w = np.linalg.eigvalsh(cov)
    if w[1] <= 1e-12 * max(w[2], 1e-300):
        raise SlimInputError(f"{source}: the points are collinear; they span no surface")


def _disagreement(normals: np.ndarray, nbrs: np.ndarray) -> float:
    """Fraction of neighbour pairs whose normals point opposite ways."""
    j = nbrs[:, 1:]
    ok = j >= 0
    cos = np.einsum("ij,ikj->ik", normals, normals[np.where(ok, j, 0)])
    return float(np.mean(cos[ok] < -0.5)) if ok.any() else 0.0


# ============================================================ local fitting
def normal_curvature_basis(u: np.ndarray, n: np.ndarray) -> np.ndarray:
    """n^T Hess(monomial) n at u for all 20 monomials: (..., 3) x2 -> (..., 20)."""
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    a, b, c = n[..., 0], n[..., 1], n[..., 2]
    o = np.zeros_like(x)
    aa, bb, cc, ab, bc, ca = a * a, b * b, c * c, a * b, b * c, c * a
    return np.stack([
        o, o, o, o,
        2 * aa, 2 * bb, 2 * cc, 2 * ab, 2 * bc, 2 * ca,
        6 * x * aa, 6 * y * bb, 6 * z * cc,
        2 * y * aa + 4 * x * ab, 2 * z * aa + 4 * x * ca,
        2 * x * bb + 4 * y * ab, 2 * z * bb + 4 * y * bc,
        2 * x * cc + 4 * z * ca, 2 * y * cc + 4 * z * bc,
        2 * (z * ab + x * bc + y * ca),
    ], axis=-1)


@dataclass
class _Fits:
    """Per node and degree (index d-1): coefficients, max error along the
    points' normals and RMS Taubin error (units of the normalized frame),
    normal flips, points used."""
    coeffs: np.ndarray  # (B, 3, 20)
    err_max: np.ndarray  # (B, 3)
    err_rms: np.ndarray  # (B, 3)
    flips: np.ndarray  # (B, 3) int
    counts: np.ndarray  # (B,)


def fit_nodes(points, normals, centers, radii, offsets, members, max_degree=3,
              normal_weight=NORMAL_WEIGHT, curvature_weight=CURVATURE_WEIGHT, min_points=None) -> _Fits:
    """Fit degrees 1..max_degree for B nodes whose points are
    members[offsets[j]:offsets[j+1]] (CSR).  Nodes of similar size are
    padded into buckets and solved together (batched matmul + eigh)."""
    b = len(centers)
    counts = np.diff(offsets)
    out = _Fits(np.zeros((b, 3, N_MONOMIALS)), np.full((b, 3), np.inf), np.full((b, 3), np.inf),
                np.zeros((b, 3), dtype=np.int64), counts.copy())
    used = np.minimum(counts, MAX_FIT_POINTS)
    for sel in _buckets(used):
        m = int(used[sel].max())
        if m == 0:
            continue
        # Point ids (len(sel), m): a node's points, evenly subsampled when it
        # has more than MAX_FIT_POINTS; -1 pads.
        col = np.arange(m)[None, :]
        valid = col < used[sel][:, None]
        step = counts[sel] / np.maximum(used[sel], 1)
        pos = offsets[sel][:, None] + np.floor(col * step[:, None]).astype(np.int64)
        pid = np.where(valid, members[np.where(valid, pos, 0)], 0)
        _fit_bucket(points, normals, centers[sel], radii[sel], pid, valid, max_degree,
                    normal_weight, curvature_weight, out, sel, min_points or MIN_POINTS)
    return out


def _buckets(counts: np.ndarray):
    """Groups of node indices with similar counts and bounded padded size."""
    if len(counts) == 0:
        return
    order = np.argsort(counts, kind="stable")
    c = counts[order]
    klass = np.floor(np.log(np.maximum(c, 1)) / math.log(1.3)).astype(np.int64)
    bounds = np.flatnonzero(np.r_[True, klass[1:] != klass[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        m = max(int(c[b - 1]), 1)
        per = max(1, BUCKET_PAIRS // m)
        for s in range(a, b, per):
            yield order[s:min(b, s + per)]


def _fit_bucket(points, normals, c, r, pid, valid, max_degree, lam, nu, out: _Fits, sel, min_points) -> None:
    nb, m = pid.shape
    w = valid.astype(np.float64)
    u = (points[pid] - c[:, None, :]) / r[:, None, None] * w[..., None]
    n = normals[pid] * w[..., None]
    bv = monomial_basis(u) * w[..., None]  # (nb, m, 20)
    bg = monomial_gradient_basis(u) * (lam * w)[..., None, None]  # (nb, m, 3, 20)
    bh = normal_curvature_basis(u, n) * (nu * w)[..., None]
    bg_rows = bg.reshape(nb, m * 3, N_MONOMIALS)
    gram = (np.matmul(bv.transpose(0, 2, 1), bv) + np.matmul(bg_rows.transpose(0, 2, 1), bg_rows)
            + np.matmul(bh.transpose(0, 2, 1), bh))
    rhs = lam * np.einsum("bmdk,bmd->bk", bg, n)
    count = np.maximum(w.sum(axis=1), 1.0)
    for deg in range(1, max_degree + 1):
        k = N_COEFFS[deg]
        g = gram[:, :k, :k].copy()
        # Ridge on the non-linear terms, relative to the data's own scale.
        scale = np.trace(g, axis1=1, axis2=2) / k
        nonlinear = MONOMIAL_DEGREE[:k] >= 2
        g[:, nonlinear, nonlinear] += (RIDGE * scale)[:, None]
        coef = _truncated_solve(g, rhs[:, :k])
        full = np.zeros((nb, N_MONOMIALS))
        full[:, :k] = coef
        # Residuals: value and gradient at every point.
        val = np.einsum("bmk,bk->bm", bv[..., :k], coef)
        grad = np.einsum("bmdk,bk->bmd", bg[..., :k], coef) / lam if lam > 0 else \
            np.einsum("bmdk,bk->bmd", monomial_gradient_basis(u)[..., :k], coef)
        gnorm = np.linalg.norm(grad, axis=-1)
        mean_g = (gnorm * w).sum(axis=1) / count
        good = mean_g > 1e-12
        full /= np.where(good, mean_g, 1.0)[:, None]
        # Distance to the zero set along each point's normal line (first
        # order): what a renderer's ray through the point meets; >= the
        # Taubin distance |g| / |grad g|, inf where grad g turns away from n.
        along = np.einsum("bmd,bmd->bm", grad, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.where(along > 0, np.abs(val) / along, np.inf) * r[:, None]
            taubin = np.where(gnorm > 0, np.abs(val) / gnorm, np.inf) * r[:, None]
        dist = np.where(valid, dist, 0.0)
        taubin = np.where(valid, taubin, 0.0)
        flips = ((along <= 0) & valid).sum(axis=1)
        emax = dist.max(axis=1)
        erms = np.sqrt((taubin**2).sum(axis=1) / count)
        emax[~good], erms[~good] = np.inf, np.inf
        few = valid.sum(axis=1) < min_points[deg]
        emax[few], erms[few] = np.inf, np.inf
        out.coeffs[sel, deg - 1] = full
        out.err_max[sel, deg - 1] = emax
        out.err_rms[sel, deg - 1] = erms
        out.flips[sel, deg - 1] = flips


def _truncated_solve(g: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Minimum-norm least squares from normal equations (B, k, k): eigen-
    decomposition with eigenvalues below TRUNCATION x the largest dropped."""
    w, v = np.linalg.eigh(g)
    top = w[:, -1:]
    inv = np.where(w > TRUNCATION * np.maximum(top, 1e-300), 1.0 / np.where(w > 0, w, 1.0), 0.0)
    proj = np.einsum("bki,bk->bi", v, rhs) * inv
    return np.einsum("bki,bi->bk", v, proj)


# ================================================================ coverage
_SEEDS: dict[tuple[int, int, bool], np.ndarray] = {}


def coverage_seeds(count: int = 48, start: int = 1, shell_only: bool = False) -> np.ndarray:
    """Deterministic seeds in the unit ball: half spread through it (Halton
    2, 3, 5), half on a shell just inside the support (Fibonacci), since a
    zero set most often leaves the data near the support's boundary (shell
    seeds project onto the zero set mostly near the support's rim).
    shell_only: all on the shell."""
    key = (count, start, shell_only)
    if key in _SEEDS:
        return _SEEDS[key]
    inner = 0 if shell_only else count // 2
    pts = []
    i = start
    while len(pts) < inner:
        p = np.array([_halton(i, 2), _halton(i, 3), _halton(i, 5)]) * 2 - 1
        if p @ p < 0.9:
            pts.append(p)
        i += 1
    shell = count - inner
    k = np.arange(shell) + 0.5
    z = 1 - 2 * k / shell
    phi = k * math.pi * (3 - math.sqrt(5)) + start
    ring = np.sqrt(1 - z * z)
    outer = 0.995 * np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)
    _SEEDS[key] = np.concatenate([np.array(pts).reshape(-1, 3), outer])
    return _SEEDS[key]


def _halton(i: int, base: int) -> float:
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def zero_set_samples(coeffs: np.ndarray, seeds: np.ndarray, iterations: int = 6):
    """Newton-project seeds (S, 3) onto each node's zero set (local units):
    returns u (B, S, 3) and ok (B, S) = converged inside the unit ball."""
    b = len(coeffs)
    x, y, z = (np.broadcast_to(seeds[:, i], (b, len(seeds))).copy() for i in range(3))
    k = [coeffs[:, i, None] for i in range(N_MONOMIALS)]
    for _ in range(iterations):
        g, gx, gy, gz = _value_gradient(k, x, y, z)
        g2 = gx * gx + gy * gy + gz * gz
        scale = np.where(g2 > 1e-24, g / np.where(g2 > 1e-24, g2, 1.0), 0.0)
        # Steps of at most half a radius keep far seeds from jumping across.
        scale *= np.minimum(1.0, 0.5 / np.maximum(np.abs(scale) * np.sqrt(g2), 1e-300))
        x -= scale * gx
        y -= scale * gy
        z -= scale * gz
    g, gx, gy, gz = _value_gradient(k, x, y, z)
    gn = np.sqrt(gx * gx + gy * gy + gz * gz)
    ok = (gn > 1e-9) & (np.abs(g) < 1e-6 * np.maximum(gn, 1e-9) + 1e-9) & (x * x + y * y + z * z < 1.0)
    return np.stack([x, y, z], axis=-1), ok


def zero_set_rim_samples(coeffs: np.ndarray, seeds: np.ndarray, rho: float | None = None, iterations: int = 8):
    """Project seeds (S, 3) onto the curve where each node's zero set meets
    the sphere |u| = rho (RIM_RHO; local units), moving within the sphere (Newton on
    g along grad g's tangential part): every seed lands on that rim curve,
    so S seeds sample it ~2 pi rho / S apart (a surface off the data is
    farthest from it there).  Returns u (B, S, 3) and ok (B, S)."""
    b = len(coeffs)
    rho = RIM_RHO if rho is None else rho
    s = seeds / np.linalg.norm(seeds, axis=1, keepdims=True) * rho
    x, y, z = (np.broadcast_to(s[:, i], (b, len(s))).copy() for i in range(3))
    k = [coeffs[:, i, None] for i in range(N_MONOMIALS)]
    for _ in range(iterations):
        g, gx, gy, gz = _value_gradient(k, x, y, z)
        radial = (gx * x + gy * y + gz * z) / (rho * rho)
        tx, ty, tz = gx - radial * x, gy - radial * y, gz - radial * z
        t2 = tx * tx + ty * ty + tz * tz
        scale = np.where(t2 > 1e-24, g / np.where(t2 > 1e-24, t2, 1.0), 0.0)
        scale *= np.minimum(1.0, 0.25 / np.maximum(np.abs(scale) * np.sqrt(t2), 1e-300))
        x, y, z = x - scale * tx, y - scale * ty, z - scale * tz
        norm = np.sqrt(x * x + y * y + z * z) / rho
        x, y, z = x / norm, y / norm, z / norm
    g, gx, gy, gz = _value_gradient(k, x, y, z)
    gn = np.sqrt(gx * gx + gy * gy + gz * gz)
    ok = (gn > 1e-9) & (np.abs(g) < 1e-6 * np.maximum(gn, 1e-9) + 1e-9)
    return np.stack([x, y, z], axis=-1), ok


def _value_gradient(k, x, y, z):
    """g and grad g of cubic coefficient columns k[i] (B, 1) at (B, S) points,
    without building the monomial basis (same order as polynomial.py)."""
    xx, yy, zz, xy, yz, zx = x * x, y * y, z * z, x * y, y * z, z * x
    g = (k[0] + k[1] * x + k[2] * y + k[3] * z + k[4] * xx + k[5] * yy + k[6] * zz + k[7] * xy + k[8] * yz
         + k[9] * zx + k[10] * xx * x + k[11] * yy * y + k[12] * zz * z + k[13] * xx * y + k[14] * xx * z
         + k[15] * yy * x + k[16] * yy * z + k[17] * zz * x + k[18] * zz * y + k[19] * xy * z)
    gx = (k[1] + 2 * k[4] * x + k[7] * y + k[9] * z + 3 * k[10] * xx + 2 * k[13] * xy + 2 * k[14] * zx
          + k[15] * yy + k[17] * zz + k[19] * yz)
    gy = (k[2] + 2 * k[5] * y + k[7] * x + k[8] * z + 3 * k[11] * yy + k[13] * xx + 2 * k[15] * xy
          + 2 * k[16] * yz + k[18] * zz + k[19] * zx)
    gz = (k[3] + 2 * k[6] * z + k[8] * y + k[9] * x + 3 * k[12] * zz + k[14] * xx + k[16] * yy
          + 2 * k[17] * zx + 2 * k[18] * yz + k[19] * xy)
    return g, gx, gy, gz


OWN_CANDIDATES = 128  # own points tried first per coverage sample
PATCH_RHO = 0.9  # after shrinking, points no leaf holds within this x its radius get their own leaf
# Leaves whose support grown by BOUNDARY_REACH holds a vertex of a mesh's
# hole or border also get their zero set's rim curve (at RIM_RHO) sampled
# every RIM_SPACING tolerances: over a hole a leaf's surface is drawn alone
# and is farthest off the data at its support's rim, where the ball's
# seeds (~0.5 radius apart there) miss flaps a few tolerances wide
# (bunny: 3.8 tol at 256 x 256).
BOUNDARY_REACH = 1.5
RIM_RHO = 0.995
RIM_SPACING = 2.0


def uncovered_radius(data: _Data, centers, radii, coeffs, seeds=None, own=None, rim: bool = False) -> np.ndarray:
    """Per node: the distance (in radii, <= 1) from its centre to the nearest
    zero-set sample that lies too far from the scan; 1 where none does.
    Without explicit seeds, larger nodes get more (their zero set is larger
    against the same allowed distance).  `own` = (starts, ends, members):
    each node's points are members[starts[j]:ends[j]]; they settle most
    samples before any global search.  `rim`: sample only the zero set's
    rim curve (zero_set_rim_samples), about RIM_SPACING tolerances apart."""
    out = np.ones(len(centers))
    if len(centers):
        size = radii / data.tol
        if rim:
            count = np.clip(2 * math.pi * size / RIM_SPACING, 8, 1024)
            bins = 2 ** np.ceil(np.log2(count)).astype(np.int64)
            groups = [(bins == m, coverage_seeds(int(m), shell_only=True)) for m in np.unique(bins)]
        elif seeds is None:
            groups = [(size < 4, coverage_seeds(24)), ((size >= 4) & (size < 8), coverage_seeds(48)),
                      ((size >= 8) & (size < 16), coverage_seeds(96)), (size >= 16, coverage_seeds(192))]
        else:
            groups = [(np.ones(len(centers), dtype=bool), seeds)]
        for mask, sd in groups:
            sel = np.flatnonzero(mask)
            if sel.size:
                sub_own = None if own is None else (own[0][sel], own[1][sel], own[2])
                out[sel] = _uncovered_radius(data, centers[sel], radii[sel], coeffs[sel], sd, sub_own, rim)
    return out


def cloud_ratio(data: _Data, x: np.ndarray, pid: np.ndarray, valid: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Point clouds: per sample x (M, 3), the least over its candidate points
    pid (M, k) of _slab_ratio (`spacing` (M,): the along allowance's)."""
    q = x[:, None, :] - data.points[pid]
    off = np.einsum("mki,mki->mk", q, data.normals[pid])
    along = np.sqrt(np.maximum(np.einsum("mki,mki->mk", q, q) - off * off, 0.0))
    return np.where(valid, _slab_ratio(data, off, along, spacing[:, None], pid), np.inf).min(axis=-1)


def _slab_ratio(data: _Data, off, along, spacing, pid):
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


def _uncovered_radius(data: _Data, centers, radii, coeffs, seeds, own, rim=False) -> np.ndarray:
    out = np.ones(len(centers))
    ns = len(seeds)
    step = max(1, 100_000 // ns)
    if own is not None:
        step = max(1, min(step, 2_000_000 // (ns * OWN_CANDIDATES)))
    reach = 2.0 * (COVERAGE_FACTOR * data.tol + COVERAGE_SPACING * float(np.percentile(data.spacing, 99)))
    for lo in range(0, len(centers), step):
        sl = slice(lo, lo + step)
        u, ok = (zero_set_rim_samples if rim else zero_set_samples)(coeffs[sl], seeds)
        x = centers[sl][:, None, :] + radii[sl][:, None, None] * u
        ratio = np.zeros(ok.shape)
        near = np.zeros(ok.shape, dtype=bool)
        if own is not None:
            near, ratio = _near_own_points(data, x, ok, own[0][sl], own[1][sl], own[2])
        flat = np.flatnonzero((ok & ~near).ravel())
        if flat.size:
            d, allowed = data.coverage_distance(x.reshape(-1, 3)[flat], reach)
            ratio.reshape(-1)[flat] = d / allowed
        ratio = np.where(ok, ratio, 0.0)
        bad = np.flatnonzero(ratio.ravel() > 1.0)
        if bad.size == 0:
            continue
        rho = np.linalg.norm(u.reshape(-1, 3)[bad], axis=1)
        np.minimum.at(out, lo + bad // ns, rho)
    return out


def _near_own_points(data: _Data, x, ok, first, last, members) -> np.ndarray:
    """(B, S) samples within the allowance of the scan near their node's own
    points (up to OWN_CANDIDATES of them, evenly picked): a cloud's slab
    test (cloud_ratio) against them all, a mesh's nearest own point, then
    its one-ring.  False means "not settled here".  Also the ratio of the
    distance found to the allowance (an upper bound)."""
    b, s, _ = x.shape
    counts = last - first
    m = int(min(OWN_CANDIDATES, max(int(counts.max()), 1)))
    col = np.arange(m)[None, :]
    used = np.minimum(counts, m)
    valid = col < used[:, None]
    pos = first[:, None] + np.floor(col * (counts / np.maximum(used, 1))[:, None]).astype(np.int64)
    pid = np.where(valid, members[np.where(valid, pos, first[:, None])], 0)
    pts = data.points[pid]  # (B, m, 3)
    d2 = (np.einsum("bsi,bsi->bs", x, x)[:, :, None] + np.einsum("bmi,bmi->bm", pts, pts)[:, None, :]
          - 2.0 * np.einsum("bsi,bmi->bsm", x, pts))
    d2 = np.where(valid[:, None, :], d2, np.inf)
    allowed = COVERAGE_FACTOR * data.tol
    if data.faces is None:
        nrm = data.normals[pid]
        off = np.einsum("bsi,bmi->bsm", x, nrm) - np.einsum("bmi,bmi->bm", pts, nrm)[:, None, :]
        along = np.sqrt(np.maximum(np.where(valid[:, None, :], d2, 0.0) - off * off, 0.0))
        nearest = np.take_along_axis(pid, np.argmin(d2, axis=2), axis=1)  # (B, S)
        ratio = _slab_ratio(data, off, along, data.spacing[nearest][..., None], pid[:, None, :])
        ratio = np.where(valid[:, None, :], ratio, np.inf).min(axis=-1)
        return ok & (ratio <= 1.0), ratio
    j = np.argmin(d2, axis=2)
    nearest = np.take_along_axis(pid, j, axis=1)  # (B, S)
    dist = np.sqrt(np.maximum(np.take_along_axis(d2, j[..., None], axis=2)[..., 0], 0.0))
    near = ok & (dist <= allowed)
    ratio = dist / allowed
    rest = np.flatnonzero((ok & ~near).ravel())
    if rest.size:
        ring = data._ring_distance(x.reshape(-1, 3)[rest], nearest.ravel()[rest], dist.ravel()[rest])
        flat = near.ravel()
        flat[rest[ring <= allowed]] = True
        near = flat.reshape(b, s)
        ratio.reshape(-1)[rest] = ring / allowed
    return near, ratio


# ================================================================== octree
@dataclass
class _Nodes:
    """Growing node table in the normalized frame."""
    centers: list = field(default_factory=list)
    radii: list = field(default_factory=list)
    degrees: list = field(default_factory=list)
    coeffs: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    rms: list = field(default_factory=list)
    flips: list = field(default_factory=list)
    counts: list = field(default_factory=list)
    parents: list = field(default_factory=list)
    leaf: list = field(default_factory=list)
    cover: list = field(default_factory=list)  # uncovered radius (1 = fully fine)
    level: list = field(default_factory=list)
    first_point: list = field(default_factory=list)  # cell range in Morton order
    last_point: list = field(default_factory=list)
    count = 0

    def add(self, **cols) -> np.ndarray:
        n = len(cols["centers"])
        for key, val in cols.items():
            getattr(self, key).append(np.asarray(val))
        ids = np.arange(self.count, self.count + n)
        self.count += n
        return ids

    def flat(self) -> "_Nodes":
        """Each column as one array (lists of one)."""
        out = _Nodes()
        for key in self.__dataclass_fields__:
            setattr(out, key, [self.array(key)] if getattr(self, key) else [])
        out.coeffs = [np.concatenate(self.coeffs)] if self.coeffs else []
        out.centers = [np.concatenate(self.centers).reshape(-1, 3)] if self.centers else []
        out.count = self.count
        return out

    def array(self, key: str) -> np.ndarray:
        parts = getattr(self, key)
        return np.concatenate(parts) if parts else np.zeros(0)


class _Octree:
    def __init__(self, data: _Data, options: FitOptions, report: _Progress):
        self.data, self.options, self.report = data, options, report
        p = data.points
        self.lo = p.min(axis=0) - 1e-9
        self.size = float(np.max(p.max(axis=0) - self.lo)) * (1 + 1e-9) + 1e-12
        depth = MORTON_DEPTH
        if options.max_level is not None:
            self.max_level = int(options.max_level)
        else:
            # Stop once cells are about the tolerance.
            self.max_level = int(min(depth, max(1, math.ceil(math.log2(self.size / data.tol)) + 1)))
        ijk = np.floor((p - self.lo) / self.size * (1 << depth)).astype(np.int64)
        from .spatial import _morton
        codes = _morton(np.clip(ijk, 0, (1 << depth) - 1))
        self.order = np.argsort(codes, kind="stable")
        self.codes = codes[self.order]
        self.depth = depth

    def run(self) -> _Nodes:
        data, opts = self.data, self.options
        nodes = _Nodes()
        n = len(data.points)
        # Active cells: ranges [start, end) of the sorted points and parent ids.
        start = np.array([0])
        end = np.array([n])
        parent = np.array([-1])
        settled = 0
        for level in range(self.max_level + 1):
            if start.size == 0:
                break
            last = level == self.max_level
            cell = self.size / (1 << level)
            c, r, offsets, members = self._supports(start, end, cell)
            fits = fit_nodes(data.points, data.normals, c, r, offsets, members, opts.max_degree,
                             opts.normal_weight, opts.curvature_weight)
            can_split = ((end - start) >= 2) & (not last)
            ch = _choose(data, opts, c, r, fits, can_split, (offsets, members))
            # Leaves that never met the tolerance (too few points to split
            # further): try smaller supports around them, down to one point.
            stuck = np.flatnonzero(ch.leaf & ~ch.within)
            if stuck.size:
                _small_supports(data, opts, c, r, ch, stuck, start, end, self.order)
            degree, coeff, err, rms, flips, cover, leaf = (ch.degree, ch.coeff, ch.err, ch.rms, ch.flips,
                                                           ch.cover, ch.leaf)
            unusable = ~np.isfinite(err) | ~np.any(coeff[:, 1:] != 0, axis=1)
            if unusable.any():
                coeff[unusable], degree[unusable], err[unusable], rms[unusable] = _fallback_planes(
                    data, c[unusable], r[unusable], offsets, members, np.flatnonzero(unusable))
            ids = nodes.add(centers=c, radii=r, degrees=degree, coeffs=coeff, errors=err, rms=rms, flips=flips,
                            counts=ch.counts, parents=parent, leaf=leaf, cover=np.where(leaf, cover, 1.0),
                            level=np.full(len(c), level), first_point=start, last_point=end)
            settled += int((end - start)[leaf].sum())
            self.report(0.08 + 0.77 * settled / n,
                        f"level {level}: {len(c)} nodes, {int(leaf.sum())} leaves, {settled}/{n} points settled")
            split = np.flatnonzero(~leaf)
            start, end, parent = self._children(start[split], end[split], ids[split], level + 1)
        return nodes

    def _supports(self, start, end, cell):
        """Centre, radius and the points inside the sphere of each cell."""
        data = self.data
        counts = end - start
        seg = np.repeat(np.arange(len(start)), counts)
        pos = np.repeat(start - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
        pts = data.points[self.order[pos]]
        c = np.zeros((len(start), 3))
        np.add.at(c, seg, pts)
        c /= counts[:, None]
        far = np.zeros(len(start))
        np.maximum.at(far, seg, np.linalg.norm(pts - c[seg], axis=1))
        r = np.maximum(RADIUS_FACTOR * far, MIN_CELL_RADIUS * cell)
        need = min(self.options.min_points, len(data.points))
        offsets, members = data.index.radius_query(c, r)
        for _ in range(MAX_GROWTH_STEPS):
            short = np.flatnonzero(np.diff(offsets) < need)
            if short.size == 0:
                break
            r[short] *= GROWTH
            offsets, members = _replace_rows(offsets, members, short, *data.index.radius_query(c[short], r[short]))
        return c, r, offsets, members

    def _children(self, start, end, ids, level):
        """Sub-ranges of the given cells at `level` (their children)."""
        if start.size == 0:
            return start, end, ids
        counts = end - start
        pos = np.repeat(start - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
        owner = np.repeat(np.arange(len(start)), counts)
        key = self.codes[pos] >> (3 * (self.depth - level))
        new = np.r_[True, (key[1:] != key[:-1]) | (owner[1:] != owner[:-1])]
        first = pos[new]
        last = np.r_[pos[np.flatnonzero(new)[1:] - 1] + 1, pos[-1] + 1]
        return first, last, ids[owner[new]]


@dataclass
class _Choice:
    """Per node: the chosen degree and fit, and what became of it."""
    degree: np.ndarray
    coeff: np.ndarray
    err: np.ndarray
    rms: np.ndarray
    flips: np.ndarray
    counts: np.ndarray
    cover: np.ndarray  # covered radius: 1 = checked fine, < 1 = off the data there, -1 = unchecked
    within: np.ndarray  # met the tolerance
    leaf: np.ndarray


def _choose(data: _Data, opts: FitOptions, c, r, fits: _Fits, can_split, own=None) -> _Choice:
    """The lowest degree within tolerance whose zero set stays on the data
    makes a leaf; nodes that fit but leave the data split when they can
    (else keep their best-covered degree for the repair); the rest split, or
    keep their lowest-error fit when they cannot."""
    ok = (fits.err_max <= data.tol) & (fits.flips == 0)
    ok[:, opts.max_degree:] = False
    degree = np.zeros(len(c), dtype=np.int64)
    rad = np.full((len(c), 3), -1.0)  # covered radius per degree; -1 = not tried
    for deg in range(1, opts.max_degree + 1):
        sel = np.flatnonzero(ok[:, deg - 1] & (degree == 0))
        if sel.size == 0:
            continue
        if opts.coverage:
            mine = None if own is None else (own[0][sel], own[0][sel + 1], own[1])
            rad[sel, deg - 1] = uncovered_radius(data, c[sel], r[sel], fits.coeffs[sel, deg - 1], own=mine)
        else:
            rad[sel, deg - 1] = 1.0
        degree[sel[rad[sel, deg - 1] >= 1.0]] = deg
    within = ok.any(axis=1)
    fitted = degree > 0
    forced_cover = within & ~fitted & ~can_split
    degree[forced_cover] = np.argmax(rad[forced_cover], axis=1) + 1
    cover = np.where(forced_cover, rad.max(axis=1), np.where(fitted, 1.0, -1.0))
    leaf = fitted | forced_cover | ~can_split
    none = degree == 0
    finite = np.where(np.isfinite(fits.err_max[:, :opts.max_degree]), fits.err_max[:, :opts.max_degree], np.inf)
    degree[none] = np.argmin(finite[none], axis=1) + 1
    rows = np.arange(len(c))
    coeff = fits.coeffs[rows, degree - 1].copy()
    err = fits.err_max[rows, degree - 1].copy()
    rms = fits.err_rms[rows, degree - 1].copy()
    flips = fits.flips[rows, degree - 1].copy()
    return _Choice(degree, coeff, err, rms, flips, fits.counts.copy(), np.where(leaf, cover, 1.0), within, leaf)


SMALL_SUPPORT_POINTS = (6, 4, 3, 2, 1)


def _small_supports(data: _Data, opts: FitOptions, c, r, ch: _Choice, rows, start, end, order) -> None:
    """For leaves over tolerance: supports holding only the k nearest points
    (k = 6, 4, 3, 2, 1; still covering the cell's own points), refitted; the
    largest k within tolerance replaces the node (in place).  With k = 1 the
    node is the point's tangent plane: an exact fit."""
    counts = end[rows] - start[rows]
    seg = np.repeat(np.arange(rows.size), counts)
    pos = np.repeat(start[rows] - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    own = np.zeros(rows.size)
    np.maximum.at(own, seg, np.linalg.norm(data.points[order[pos]] - c[rows][seg], axis=1))
    radius, sub = _k_supports(data, opts, c[rows], 1.05 * own, r[rows], require_cover=False)
    better = sub.within
    idx = rows[better]
    r[idx] = radius[better]
    for name in ("degree", "coeff", "err", "rms", "flips", "counts", "cover", "within"):
        getattr(ch, name)[idx] = getattr(sub, name)[better]


def _k_supports(data: _Data, opts: FitOptions, centres, min_radius, max_radius, require_cover: bool):
    """Fits on supports around `centres` holding their k nearest points,
    k = 6, 4, 3, 2, 1: per centre the largest k within tolerance (and, with
    require_cover, on the data).  Returns (radius, _Choice); centres that
    none fits keep within = False."""
    n = len(centres)
    kmax = SMALL_SUPPORT_POINTS[0] + 1
    dist, _ = data.index.knn(centres, kmax)
    radius = np.full(n, np.nan)
    out = None
    todo = np.arange(n)
    for k in SMALL_SUPPORT_POINTS:
        if todo.size == 0:
            break
        dk, dk1 = dist[todo, k - 1], dist[todo, k]
        rad = np.where(np.isfinite(dk1), 0.5 * (dk + dk1), 1.05 * dk)
        rad = np.clip(rad, min_radius[todo], max_radius[todo])
        rad = np.maximum(rad, 1e-9)
        offsets, members = data.index.radius_query(centres[todo], rad)
        fits = fit_nodes(data.points, data.normals, centres[todo], rad, offsets, members, opts.max_degree,
                         opts.normal_weight, opts.curvature_weight, min_points={1: 1, 2: 6, 3: 12})
        sub = _choose(data, opts, centres[todo], rad, fits, np.zeros(todo.size, dtype=bool), (offsets, members))
        if out is None:
            out = _Choice(*(np.zeros((n,) + getattr(sub, f).shape[1:], getattr(sub, f).dtype)
                            for f in _Choice.__dataclass_fields__))
        good = sub.within & (sub.cover >= 1.0) if require_cover else sub.within
        # The last k keeps whatever it got, so every centre has a node.
        keep = good | (k == SMALL_SUPPORT_POINTS[-1])
        for name in _Choice.__dataclass_fields__:
            getattr(out, name)[todo[keep]] = getattr(sub, name)[keep]
        out.within[todo[keep]] = good[keep]
        radius[todo[keep]] = rad[keep]
        todo = todo[~keep]
    return radius, out


def _patch_nodes(data: _Data, opts: FitOptions, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, _Choice]:
    """Small leaves centred on the points `ids` that no leaf covers any more
    (after shrinking; a few points along the data's edges): the largest
    k-nearest support within tolerance and on the data, else the point's
    tangent plane in a support no larger than the coverage allowance (so it
    cannot leave the data)."""
    c = data.points[ids]
    radius, ch = _k_supports(data, opts, c, np.full(ids.size, 1e-9), np.full(ids.size, np.inf), True)
    plane = ~ch.within
    radius[plane] = np.minimum(radius[plane], COVERAGE_FACTOR * data.tol)
    ch.cover[plane] = 1.0
    return c, radius, ch


def _replace_rows(offsets, members, rows, sub_offsets, sub_members):
    """CSR with the given rows' member lists replaced."""
    counts = np.diff(offsets).copy()
    counts[rows] = np.diff(sub_offsets)
    new_offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=new_offsets[1:])
    out = np.empty(int(new_offsets[-1]), dtype=np.int64)
    keep = np.ones(len(counts), dtype=bool)
    keep[rows] = False
    # Old rows that stay.
    kr = np.flatnonzero(keep)
    kc = counts[kr]
    src = np.repeat(offsets[kr] - (np.cumsum(kc) - kc), kc) + np.arange(int(kc.sum()))
    dst = np.repeat(new_offsets[kr] - (np.cumsum(kc) - kc), kc) + np.arange(int(kc.sum()))
    out[dst] = members[src]
    rc = counts[rows]
    dst = np.repeat(new_offsets[rows] - (np.cumsum(rc) - rc), rc) + np.arange(int(rc.sum()))
    out[dst] = sub_members
    return new_offsets, out


def _fallback_planes(data: _Data, c, r, offsets, members, rows):
    """A plane through the points' centroid with their mean normal, for
    nodes whose polynomial fits all failed (too few or degenerate points);
    a node with no points at all gets a plane through its centre."""
    counts = offsets[rows + 1] - offsets[rows]
    seg = np.repeat(np.arange(rows.size), counts)
    pos = np.repeat(offsets[rows] - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    ids = members[pos]
    u = (data.points[ids] - c[seg]) / r[seg, None]
    mean_u = np.zeros((rows.size, 3))
    np.add.at(mean_u, seg, u)
    mean_u /= np.maximum(counts, 1)[:, None]
    nrm = np.zeros((rows.size, 3))
    np.add.at(nrm, seg, data.normals[ids])
    length = np.linalg.norm(nrm, axis=1)
    nrm = np.where(length[:, None] > 0, nrm / np.where(length > 0, length, 1.0)[:, None], [0.0, 0.0, 1.0])
    k = np.zeros((rows.size, N_MONOMIALS))
    k[:, 1:4] = nrm
    k[:, 0] = -np.einsum("ij,ij->i", nrm, mean_u)
    err = np.zeros(rows.size)
    np.maximum.at(err, seg, np.abs(np.einsum("ij,ij->i", u, nrm[seg]) + k[seg, 0]))
    err = np.where(counts > 0, err * r, r)
    return k, np.ones(rows.size, dtype=np.int64), err, err.copy()


# ================================================================== repair
def _repair_coverage(data: _Data, nodes: _Nodes, options: FitOptions, report: _Progress,
                     order: np.ndarray) -> _Nodes:
    """Shrink every leaf that draws surface away from the data to the radius
    where its zero set is still covered (coefficients rescaled, so the
    surface inside does not move and |grad g| stays ~1); then count the
    points that no leaf covers any more."""
    nodes = nodes.flat()
    cover = nodes.cover[0]
    leaf = nodes.leaf[0].astype(bool)
    centers, radii, coeffs = nodes.centers[0], nodes.radii[0].astype(np.float64), nodes.coeffs[0]
    unchecked = np.flatnonzero(leaf & (cover < 0))
    if unchecked.size:
        report(0.86, f"checking {unchecked.size} leaves over tolerance for surface off the data")
        cover[unchecked] = uncovered_radius(data, centers[unchecked], radii[unchecked], coeffs[unchecked])
    # Leaves at a mesh's holes and borders draw their surface alone there
    # (no neighbour to blend with), so a miss of the sparse first samples
    # shows as it is: check their rim curves too (also after shrinking).
    rim = _leaves_at_mesh_boundary(data, centers, radii, leaf)
    at_rim = np.zeros(len(radii), dtype=bool)
    at_rim[rim] = True
    if rim.size:
        report(0.87, f"checking the rims of {rim.size} leaves at the mesh's borders")
        own = (nodes.first_point[0][rim], nodes.last_point[0][rim], order)
        cover[rim] = np.minimum(cover[rim], uncovered_radius(data, centers[rim], radii[rim], coeffs[rim],
                                                             own=own, rim=True))
    # Shrinking exposes zero-set parts the first samples missed: re-check
    # the shrunk leaves (denser seeds) until they pass.
    bad = np.flatnonzero(leaf & (cover < 1.0))
    shrunk = np.zeros(len(radii), dtype=bool)
    for round_ in range(6):
        if bad.size == 0:
            break
        report(0.88 + 0.02 * round_, f"shrinking {bad.size} leaves to where the data is")
        factor = np.maximum(cover[bad] * 0.97, 0.05)
        radii[bad] *= factor
        # u_new = u / factor: term of degree d scales by factor^d; one more
        # 1 / factor keeps the gradient at unit size.
        coeffs[bad] *= factor[:, None] ** (MONOMIAL_DEGREE[None, :] - 1)
        shrunk[bad] = True
        cover[bad] = uncovered_radius(data, centers[bad], radii[bad], coeffs[bad], coverage_seeds(192))
        edge = bad[at_rim[bad]]
        if edge.size:
            cover[edge] = np.minimum(cover[edge], uncovered_radius(data, centers[edge], radii[edge], coeffs[edge],
                                                                   rim=True))
        bad = bad[cover[bad] < 1.0]
    nodes.radii = [radii]
    nodes.cover = [cover]
    data.info["shrunk_leaves"] = int(shrunk.sum())
    data.info["leaves_off_data"] = int(np.sum(leaf & (cover < 1.0)))
    if shrunk.any():
        # Points that no leaf covers any more get small leaves of their own,
        # siblings of the leaf that owned them (so that leaf stays a leaf).
        # "Covered": well inside some leaf (the surface near a point at the
        # very rim of its only leaf may lie just outside it).
        ids = np.flatnonzero(leaf)
        pid, _ = SphereIndex(centers[ids], radii[ids] * PATCH_RHO).point_pairs(data.points)
        lost = np.setdiff1d(np.arange(len(data.points)), pid)
        data.info["patched_points"] = int(lost.size)
        if lost.size:
            report(0.97, f"{lost.size} points lost their cover: small leaves for them")
            c, r, ch = _patch_nodes(data, options, lost)
            owner = _point_owner(nodes, order)[lost]
            nodes.add(centers=c, radii=r, degrees=ch.degree, coeffs=ch.coeff, errors=ch.err, rms=ch.rms,
                      flips=ch.flips, counts=ch.counts, parents=nodes.parents[0][owner], leaf=np.ones(len(c), bool),
                      cover=ch.cover, level=nodes.level[0][owner] + 1,
                      first_point=np.zeros(len(c), np.int64), last_point=np.zeros(len(c), np.int64))
            nodes = nodes.flat()
    return nodes


def _leaves_at_mesh_boundary(data: _Data, centers, radii, candidates) -> np.ndarray:
    """Indices of the candidate nodes whose support, grown by
    BOUNDARY_REACH, holds a vertex of a mesh's hole or border."""
    ids = np.flatnonzero(candidates)
    rim = data.boundary_vertices()
    if ids.size == 0 or rim.size == 0:
        return np.zeros(0, dtype=np.int64)
    _, sphere = SphereIndex(centers[ids], radii[ids] * BOUNDARY_REACH).point_pairs(data.points[rim])
    return ids[np.unique(sphere)]


def _point_owner(nodes: _Nodes, order: np.ndarray) -> np.ndarray:
    """The leaf whose octree cell holds each point (normalized-point ids)."""
    leaf = np.flatnonzero(nodes.leaf[0].astype(bool))
    first, last = nodes.first_point[0][leaf], nodes.last_point[0][leaf]
    counts = last - first
    pos = np.repeat(first - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    owner = np.full(len(order), -1, dtype=np.int64)
    owner[order[pos]] = np.repeat(leaf, counts)
    return owner


# ================================================================ assemble
def _assemble(data: _Data, nodes: _Nodes, options: FitOptions) -> SlimModel:
    centers = nodes.array("centers").reshape(-1, 3)
    radii = nodes.array("radii").astype(np.float64)
    degrees = nodes.array("degrees").astype(np.int8)
    coeffs = np.concatenate(nodes.coeffs).reshape(-1, N_MONOMIALS)
    # Zero the terms above each node's degree (exactly).
    coeffs = np.where(MONOMIAL_DEGREE[None, :] <= degrees[:, None], coeffs, 0.0)
    # Renormalize so |grad g| ~ 1 on the node's own zero set samples is not
    # needed: fit_nodes already scaled by the mean gradient at its points.
    errors = np.where(np.isfinite(nodes.array("errors")), nodes.array("errors"), 0.0)
    rms = np.where(np.isfinite(nodes.array("rms")), nodes.array("rms"), 0.0)
    parents = nodes.array("parents").astype(np.int64)
    model = SlimModel(centers, radii, degrees, coeffs, parents, errors, data.oriented, {})
    model = model.transformed(data.scale, data.offset)
    leaf = model.is_leaf
    over = int(np.sum(errors[leaf] > data.tol * 1.000001))
    model.metadata = {
        "source": data.info.get("source", ""),
        "fit": {
            "tolerance": tolerance_for(options, data.diag),
            "tolerance_option": options.tolerance,
            "relative": options.relative,
            "max_degree": options.max_degree,
            "diag": data.diag,
            "input_points": data.info["input_points"],
            "points_used": int(len(data.points)),
            "dropped": data.info["dropped"],
            "normals": data.info["normals"],
            "leaves_over_tolerance": over,
            "rms_errors_of_leaves": float(np.sqrt(np.mean((rms[leaf] * data.scale) ** 2))) if leaf.any() else 0.0,
            "degree_histogram": {str(d): int(np.sum(degrees[leaf] == d)) for d in (1, 2, 3)},
            "shrunk_leaves": int(data.info.get("shrunk_leaves", 0)),
            **{k: data.info[k] for k in ("normals_flipped", "normals_reoriented", "normal_components",
                                         "leaves_off_data", "patched_points") if k in data.info},
        },
    }
    model.validate()
    return model
