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
from ..model.polynomial import MONOMIAL_DEGREE, MONOMIAL_EXPONENTS, N_COEFFS, N_MONOMIALS, monomial_basis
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
    rows = _curvature_rows(u[..., 0], u[..., 1], u[..., 2], n[..., 0], n[..., 1], n[..., 2])
    return np.concatenate([np.zeros(np.shape(u)[:-1] + (4,)), np.moveaxis(rows, 0, -1)], axis=-1)


def _curvature_rows(x, y, z, a, b, c) -> np.ndarray:
    """normal_curvature_basis' non-zero monomials (4..19; the linear ones
    have no Hessian), component-major: (16, ...) for u = (x, y, z) and
    n = (a, b, c), each row contiguous (what a Gram's matmul wants)."""
    out = np.empty((16,) + np.shape(x))
    aa, bb, cc, ab, bc, ca = a * a, b * b, c * c, a * b, b * c, c * a
    for row, term in enumerate((aa, bb, cc, ab, bc, ca)):
        np.multiply(term, 2, out=out[row])
    out[6] = 6 * x * aa
    out[7] = 6 * y * bb
    out[8] = 6 * z * cc
    out[9] = 2 * y * aa + 4 * x * ab
    out[10] = 2 * z * aa + 4 * x * ca
    out[11] = 2 * x * bb + 4 * y * ab
    out[12] = 2 * z * bb + 4 * y * bc
    out[13] = 2 * x * cc + 4 * z * ca
    out[14] = 2 * y * cc + 4 * z * bc
    out[15] = 2 * (z * ab + x * bc + y * ca)
    return out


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
    # Component-major copies (3, N): the buckets gather rows of them.
    points_t, normals_t = np.ascontiguousarray(points.T), np.ascontiguousarray(normals.T)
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
        _fit_bucket(points_t, normals_t, centers[sel], radii[sel], pid, valid, max_degree,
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


def _derivative_matrices() -> np.ndarray:
    """D (3, 20, 20): d(monomial j)/du_a = sum_i monomial_i D[a, i, j], since
    the derivative of a monomial is a monomial of one degree less times its
    exponent (polynomial.py order).  So the gradient rows of a fit are its
    value rows times D: a bucket's normal equations for the gradient terms
    follow from the value Gram alone (D^T (B^T B) D), without the (B, m, 3,
    20) gradient design matrix."""
    index = {tuple(e): i for i, e in enumerate(MONOMIAL_EXPONENTS.tolist())}
    d = np.zeros((3, N_MONOMIALS, N_MONOMIALS))
    for j, e in enumerate(MONOMIAL_EXPONENTS.tolist()):
        for a in range(3):
            if e[a]:
                lower = list(e)
                lower[a] -= 1
                d[a, index[tuple(lower)], j] = e[a]
    return d


DERIVATIVE = _derivative_matrices()
# D has at most one entry per column: monomial j's a-derivative is
# _EXPONENT[a, j] x monomial _LOWER[a, j] (0 x monomial 0 where it is 0).
_LOWER = DERIVATIVE.argmax(axis=1)
_EXPONENT = DERIVATIVE.max(axis=1)


def gradient_gram(value_gram: np.ndarray) -> np.ndarray:
    """sum_a D_a^T G D_a for value Grams G (B, 20, 20): the Gram of the
    gradient rows (monomial_gradient_basis) of the same weighted points."""
    out = np.zeros_like(value_gram)
    for a in range(3):
        e = _EXPONENT[a]
        out += value_gram[:, _LOWER[a][:, None], _LOWER[a][None, :]] * (e[:, None] * e[None, :])
    return out


def gradient_rhs(value_moments: np.ndarray) -> np.ndarray:
    """sum_a D_a^T M[..., a] for M = B^T n (B, 20, 3): the gradient rows'
    right-hand side (monomial_gradient_basis contracted with the normals)."""
    return sum(value_moments[:, _LOWER[a], a] * _EXPONENT[a] for a in range(3))


def _fit_bucket(points_t, normals_t, c, r, pid, valid, max_degree, lam, nu, out: LocalFits, sel, min_points) -> None:
    nb, m = pid.shape
    w = valid.astype(np.float64)
    # Coordinates component-major, (3, nb, m): every row below is contiguous.
    u = (np.take(points_t, pid, axis=1) - c.T[:, :, None]) / r[None, :, None] * w
    n = np.take(normals_t, pid, axis=1) * w
    bv = monomial_basis(np.moveaxis(u, 0, -1))  # (nb, m, 20)
    bv *= w[..., None]
    bh = _curvature_rows(*u, *n)  # (16, nb, m): monomials 4..19 (the others have no Hessian)
    bh *= nu * w
    # Batched matrix products (BLAS): the bulk of a fit.  The gradient rows
    # (weight lam) are the value rows times DERIVATIVE, so their Gram and
    # right-hand side come from the value rows' (exactly, up to rounding).
    gv = np.matmul(bv.transpose(0, 2, 1), bv)
    gram = gv + (lam * lam) * gradient_gram(gv)
    bh = bh.transpose(1, 0, 2)  # (nb, 16, m)
    gram[:, 4:, 4:] += np.matmul(bh, bh.transpose(0, 2, 1))
    rhs = (lam * lam) * gradient_rhs(np.matmul(n.transpose(1, 0, 2), bv).transpose(0, 2, 1))
    count = np.maximum(w.sum(axis=1), 1.0)
    npts = valid.sum(axis=1)
    degrees = [d for d in range(1, max_degree + 1) if not (npts < min_points[d]).all()]
    if not degrees:  # no node here has points enough for any degree: out keeps 0 / inf
        return
    coefs = {}
    for deg in degrees:
        k = N_COEFFS[deg]
        g = gram[:, :k, :k].copy()
        # Ridge on the non-linear terms, relative to the data's own scale.
        scale = np.trace(g, axis1=1, axis2=2) / k
        nonlinear = MONOMIAL_DEGREE[:k] >= 2
        g[:, nonlinear, nonlinear] += (RIDGE * scale)[:, None]
        full = np.zeros((nb, N_MONOMIALS))
        full[:, :k] = _truncated_solve(g, rhs[:, :k])
        coefs[deg] = full
    # Residuals of every degree at once: value and gradient (the gradient's
    # coefficients are DERIVATIVE @ coef) at every point, one matmul.
    stack = np.stack([coefs[d] for d in degrees], axis=2)  # (nb, 20, D)
    q = np.concatenate([stack] + [np.matmul(DERIVATIVE[a], stack) for a in range(3)], axis=2)
    res = np.matmul(bv, q)  # (nb, m, 4 D): values, then the x, y, z gradients
    nd = len(degrees)
    vals = res[..., :nd]
    gx, gy, gz = res[..., nd:2 * nd], res[..., 2 * nd:3 * nd], res[..., 3 * nd:]
    gnorm = np.sqrt(gx * gx + gy * gy + gz * gz)
    along = gx * n[0][..., None] + gy * n[1][..., None] + gz * n[2][..., None]
    mean_g = (gnorm * w[..., None]).sum(axis=1) / count[:, None]  # (nb, D)
    for j, deg in enumerate(degrees):
        few = npts < min_points[deg]
        full = coefs[deg]
        val, gn, al = vals[..., j], gnorm[..., j], along[..., j]
        good = mean_g[:, j] > 1e-12
        full /= np.where(good, mean_g[:, j], 1.0)[:, None]
        # Distance to the zero set along each point's normal line (first
        # order): what a renderer's ray through the point meets; >= the
        # Taubin distance |g| / |grad g|, inf where grad g turns away from n.
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.where(al > 0, np.abs(val) / al, np.inf) * r[:, None]
            taubin = np.where(gn > 0, np.abs(val) / gn, np.inf) * r[:, None]
        dist = np.where(valid, dist, 0.0)
        taubin = np.where(valid, taubin, 0.0)
        flips = ((al <= 0) & valid).sum(axis=1)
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
    decomposition with eigenvalues below TRUNCATION x the largest dropped.
    Where no eigenvalue is that small, that is the plain solve: a matrix
    that stays positive definite after subtracting TRUNCATION x its trace
    (>= its largest eigenvalue) from the diagonal has none, and is solved
    by Cholesky (several times cheaper than eigh, which the rest, near-
    degenerate or empty, still get; on scans nearly every node is plain)."""
    t = np.trace(g, axis1=1, axis2=2)
    plain = t > 0
    shifted = g[plain] - (TRUNCATION * t[plain])[:, None, None] * np.eye(g.shape[1])
    try:
        np.linalg.cholesky(shifted)
    except np.linalg.LinAlgError:  # some are not: find which
        plain[plain] = positive_definite(shifted)
    out = np.empty(rhs.shape)
    if plain.any():
        try:
            factor = np.linalg.cholesky(g[plain])
        except np.linalg.LinAlgError:  # only by rounding at the margin: leave them to eigh
            plain[:] = False
        else:
            out[plain] = cholesky_solve(factor, rhs[plain])
    if not plain.all():
        out[~plain] = _eigen_solve(g[~plain], rhs[~plain])
    return out


def _eigen_solve(g: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(g)
    top = w[:, -1:]
    inv = np.where(w > TRUNCATION * np.maximum(top, 1e-300), 1.0 / np.where(w > 0, w, 1.0), 0.0)
    proj = np.einsum("bki,bk->bi", v, rhs) * inv
    return np.einsum("bki,bi->bk", v, proj)


def positive_definite(a: np.ndarray) -> np.ndarray:
    """Per symmetric matrix (B, k, k): whether its Cholesky factorization
    succeeds (every pivot > 0), vectorised over the batch (batch-last, one
    step per column)."""
    f = np.ascontiguousarray(np.moveaxis(np.asarray(a, dtype=np.float64), 0, -1))
    ok = np.ones(f.shape[-1], dtype=bool)
    for j in range(f.shape[0]):
        d = f[j, j]
        good = d > 0
        ok &= good
        col = f[j + 1:, j] / np.sqrt(np.where(good, d, 1.0))
        f[j + 1:, j + 1:] -= col[:, None, :] * col[None, :, :]
    return ok


def cholesky_solve(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x (B, k) with L L^T x = rhs for lower Cholesky factors L (B, k, k):
    forward and back substitution, vectorised over the batch."""
    low = np.ascontiguousarray(np.moveaxis(factor, 0, -1))  # (k, k, B): each step reads contiguous rows
    k = low.shape[0]
    r = np.ascontiguousarray(rhs.T)
    y = np.empty_like(r)
    for j in range(k):
        y[j] = (r[j] - np.einsum("ib,ib->b", low[j, :j], y[:j])) / low[j, j]
    x = np.empty_like(r)
    for j in range(k - 1, -1, -1):
        x[j] = (y[j] - np.einsum("ib,ib->b", low[j + 1:, j], x[j + 1:])) / low[j, j]
    return x.T
