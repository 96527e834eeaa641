"""Local fits: per node, degrees 1, 2 and 3 by least squares on its points,
in float64 and in the node's radius-scaled local frame (u = (x - c) / r,
polynomial.py order):
    g(u_i) = 0,   grad g(u_i) = n_i (weight NORMAL_WEIGHT),
    n_i^T Hess g(u_i) n_i = 0 (weight CURVATURE_WEIGHT: a signed distance
    has no curvature along its gradient; this keeps second sheets away),
with a small ridge on the non-linear terms, solved by a truncated
eigen-decomposition of the normal equations (relative cut-off), so
near-degenerate neighbourhoods get a lower-degree answer instead of
exploding coefficients.  Then g is scaled so |grad g| ~ 1 on its points: g
is about a signed distance in local units, g < 0 inside.  The error is the
first-order distance from each point to the zero set along its normal,
|g| / (grad g . n) * r (>= the Taubin distance; what a renderer's ray
through the point meets; grad g turning away from n is a flip).  Nodes of
similar size are padded into buckets and solved together."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..defaults import FIT_MAX_DEGREE
from ..model.polynomial import MONOMIAL_DEGREE, N_COEFFS, N_MONOMIALS, monomial_basis, monomial_gradient_basis
from .constants import (
    BUCKET_GROWTH,
    BUCKET_PAIRS,
    CURVATURE_WEIGHT,
    MAX_FIT_POINTS,
    MIN_POINTS,
    NORMAL_WEIGHT,
    RIDGE,
    TRUNCATION,
)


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
class LocalFits:
    """Per node and degree (index d-1): coefficients, max error along the
    points' normals and RMS Taubin error (units of the normalized frame),
    normal flips, points used.  A degree a node has too few points for has
    infinite errors (and zero coefficients where no node of its bucket has
    enough: such a bucket does not solve it)."""
    coeffs: np.ndarray  # (B, 3, 20)
    err_max: np.ndarray  # (B, 3)
    err_rms: np.ndarray  # (B, 3)
    flips: np.ndarray  # (B, 3) int
    counts: np.ndarray  # (B,)


def fit_nodes(points, normals, centers, radii, offsets, members, max_degree=FIT_MAX_DEGREE,
              normal_weight=NORMAL_WEIGHT, curvature_weight=CURVATURE_WEIGHT, min_points=None) -> LocalFits:
    """Fit degrees 1..max_degree for B nodes whose points are
    members[offsets[j]:offsets[j+1]] (CSR).  Nodes of similar size are
    padded into buckets and solved together (batched matmul + eigh)."""
    b = len(centers)
    counts = np.diff(offsets)
    out = LocalFits(np.zeros((b, 3, N_MONOMIALS)), np.full((b, 3), np.inf), np.full((b, 3), np.inf),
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
    klass = np.floor(np.log(np.maximum(c, 1)) / math.log(BUCKET_GROWTH)).astype(np.int64)
    bounds = np.flatnonzero(np.r_[True, klass[1:] != klass[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        m = max(int(c[b - 1]), 1)
        per = max(1, BUCKET_PAIRS // m)
        for s in range(a, b, per):
            yield order[s:min(b, s + per)]


def _fit_bucket(points, normals, c, r, pid, valid, max_degree, lam, nu, out: LocalFits, sel, min_points) -> None:
    nb, m = pid.shape
    w = valid.astype(np.float64)
    u = (np.take(points, pid, axis=0) - c[:, None, :]) / r[:, None, None] * w[..., None]  # take: faster row gathers
    n = np.take(normals, pid, axis=0) * w[..., None]
    # Weighted in place: the (nb, m, 3, 20) gradient rows are a bucket's largest array.
    bv = monomial_basis(u)  # (nb, m, 20)
    bv *= w[..., None]
    bg = monomial_gradient_basis(u)  # (nb, m, 3, 20)
    bg *= (lam * w)[..., None, None]
    bh = normal_curvature_basis(u, n)
    bh *= (nu * w)[..., None]
    bg_rows = bg.reshape(nb, m * 3, N_MONOMIALS)
    gram = (np.matmul(bv.transpose(0, 2, 1), bv) + np.matmul(bg_rows.transpose(0, 2, 1), bg_rows)
            + np.matmul(bh.transpose(0, 2, 1), bh))
    # Batched matrix products (BLAS) rather than einsum: the bulk of a fit.
    rhs = lam * np.matmul(bg_rows.transpose(0, 2, 1), n.reshape(nb, m * 3, 1))[..., 0]
    count = np.maximum(w.sum(axis=1), 1.0)
    for deg in range(1, max_degree + 1):
        few = valid.sum(axis=1) < min_points[deg]
        if few.all():  # no node here has points enough for this degree: out keeps 0 / inf
            continue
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
        val = np.matmul(bv[..., :k], coef[:, :, None])[..., 0]
        grad = np.matmul(bg[..., :k], coef[:, None, :, None])[..., 0] / lam if lam > 0 else \
            np.matmul(monomial_gradient_basis(u)[..., :k], coef[:, None, :, None])[..., 0]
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

