"""Deep synthetic SLIM hierarchies of an analytic surface (LOD proofs, benchmarks).

The surface is a rippled torus: a tube of varying radius around a circle,

    S(theta, phi) = R (cos theta, sin theta, 0) + rho(theta, phi) N0(theta, phi),
    N0 = (cos theta cos phi, sin theta cos phi, sin phi),
    rho = a + sum_k A_k sin(m_k theta) sin(n_k phi)      (m_k, n_k integers)

The parameter square is split into a grid of root patches, and every patch
into 2 x 2 children, level after level (a quadtree per root).  Each node
carries the surface's *osculating paraboloid* at its patch centre p0 (exact
second-order local quadric, from the analytic first and second derivatives):

    g(x) = n.(x - p0) - 1/2 (x - p0)^T S3 (x - p0),   S3 = J+^T II J+,

n the unit outward normal, II the second fundamental form, J+ the
pseudo-inverse of the parametric Jacobian; in radius-scaled local
coordinates u = (x - p0) / r this is  g(u) = n.u - (r/2) u^T S3 u  (degree 2,
oriented, a height field over the tangent plane, so no stray sheets).
The support radius is `support_factor` times the largest distance from p0 to
the patch's corners and edge midpoints.

Per-node errors are real: the largest first-order distance |g| / |grad g|
(model units) of true surface points inside the support, sampled on a 5 x 5
parameter grid over twice the patch.  They shrink like r^3 with depth.
"""

from __future__ import annotations

import math

import numpy as np

from slim_addon.core.errors import SlimInputError
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import coefficient_columns, distance_estimate

DEFAULT_RIPPLES = ((0.04, 12, 5), (0.012, 36, 14))
_ERROR_GRID = 5
_ERROR_SPAN = 2.0  # sample over this many patch widths around the centre


def rippled_torus(roots: tuple[int, int] = (12, 5), levels: int = 8, major_radius: float = 1.0,
                  minor_radius: float = 0.4, ripples=DEFAULT_RIPPLES, support_factor: float = 1.5,
                  chunk: int = 131072) -> SlimModel:
    """A quadtree SLIM hierarchy of the rippled torus: roots[0] x roots[1]
    root patches (theta x phi), `levels` levels (roots are level 0), so
    roots[0]*roots[1]*(4**levels - 1)/3 nodes and roots[0]*roots[1]*4**(levels-1)
    leaves.  The defaults give 1,310,700 nodes and 983,040 leaves.
    Nodes are in breadth-first order with the four children of a node adjacent."""
    n_theta, n_phi = (int(v) for v in roots)
    levels = int(levels)
    ripples = tuple((float(a), int(m), int(n)) for a, m, n in ripples)
    if n_theta < 3 or n_phi < 3:
        raise SlimInputError(f"rippled_torus needs at least 3 x 3 root patches, got {roots!r}")
    if not 1 <= levels <= 12:
        raise SlimInputError(f"rippled_torus levels must be 1..12, got {levels}")
    amplitude = sum(abs(a) for a, _, _ in ripples)
    if not (0 < major_radius and 0 < minor_radius - amplitude and minor_radius + amplitude < major_radius):
        raise SlimInputError("rippled_torus needs 0 < minor_radius - ripple amplitude and "
                             "minor_radius + ripple amplitude < major_radius")
    if not support_factor >= 1.0:
        raise SlimInputError(f"support_factor must be >= 1, got {support_factor!r}")
    shape = _Torus(major_radius, minor_radius, ripples)

    # Quadtree grid coordinates, breadth-first with siblings adjacent.
    gi = [np.repeat(np.arange(n_theta, dtype=np.int64), n_phi)]
    gj = [np.tile(np.arange(n_phi, dtype=np.int64), n_theta)]
    parents = [np.full(n_theta * n_phi, -1, dtype=np.int64)]
    offset = 0
    for _ in range(1, levels):
        prev = len(gi[-1])
        kid = np.arange(4, dtype=np.int64)
        gi.append((2 * gi[-1][:, None] + (kid >> 1)).ravel())
        gj.append((2 * gj[-1][:, None] + (kid & 1)).ravel())
        parents.append(np.repeat(np.arange(offset, offset + prev), 4))
        offset += prev

    out = []
    for level, (i, j) in enumerate(zip(gi, gj)):
        d_theta = 2 * math.pi / (n_theta << level)
        d_phi = 2 * math.pi / (n_phi << level)
        for lo in range(0, len(i), chunk):
            out.append(_nodes(shape, (i[lo:lo + chunk] + 0.5) * d_theta, (j[lo:lo + chunk] + 0.5) * d_phi,
                              d_theta, d_phi, support_factor))
    centers, radii, coeffs, errors = (np.concatenate(col) for col in zip(*out))
    n = len(radii)
    return SlimModel(
        centers, radii, np.full(n, 2, dtype=np.int8), coeffs, np.concatenate(parents), errors, True,
        {"source": "synthetic rippled torus (osculating paraboloids)",
         "synthetic": {"surface": "rippled_torus", "roots": [n_theta, n_phi], "levels": levels,
                       "major_radius": major_radius, "minor_radius": minor_radius,
                       "ripples": [list(r) for r in ripples], "support_factor": support_factor}},
    )


class _Torus:
    def __init__(self, major: float, minor: float, ripples) -> None:
        self.R, self.a, self.ripples = major, minor, ripples

    def point(self, th: np.ndarray, ph: np.ndarray) -> np.ndarray:
        ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
        rho = self.a + sum(a * np.sin(m * th) * np.sin(n * ph) for a, m, n in self.ripples)
        return np.stack([(self.R + rho * cp) * ct, (self.R + rho * cp) * st, rho * sp + 0 * th], axis=-1)

    def derivatives(self, th: np.ndarray, ph: np.ndarray):
        """S and its first and second parametric derivatives, each (..., 3)."""
        ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
        rho, r_t, r_p = self.a + 0 * th, 0 * th, 0 * th
        r_tt, r_tp, r_pp = 0 * th, 0 * th, 0 * th
        for a, m, n in self.ripples:
            sm, cm, sn, cn = np.sin(m * th), np.cos(m * th), np.sin(n * ph), np.cos(n * ph)
            rho = rho + a * sm * sn
            r_t = r_t + a * m * cm * sn
            r_p = r_p + a * n * sm * cn
            r_tt = r_tt - a * m * m * sm * sn
            r_tp = r_tp + a * m * n * cm * cn
            r_pp = r_pp - a * n * n * sm * sn
        zero = 0 * th
        circ = np.stack([ct, st, zero], -1) * self.R
        circ_t = np.stack([-st, ct, zero], -1) * self.R
        n0 = np.stack([ct * cp, st * cp, sp], -1)
        n0_t = np.stack([-st * cp, ct * cp, zero], -1)
        n0_p = np.stack([-ct * sp, -st * sp, cp], -1)
        n0_tt = np.stack([-ct * cp, -st * cp, zero], -1)
        n0_tp = np.stack([st * sp, -ct * sp, zero], -1)
        e = lambda v: v[..., None]  # noqa: E731  (scalar field -> broadcast over xyz)
        s = circ + e(rho) * n0
        s_t = circ_t + e(r_t) * n0 + e(rho) * n0_t
        s_p = e(r_p) * n0 + e(rho) * n0_p
        s_tt = -circ + e(r_tt) * n0 + 2 * e(r_t) * n0_t + e(rho) * n0_tt
        s_tp = e(r_tp) * n0 + e(r_t) * n0_p + e(r_p) * n0_t + e(rho) * n0_tp
        s_pp = e(r_pp) * n0 + 2 * e(r_p) * n0_p - e(rho) * n0
        return s, s_t, s_p, s_tt, s_tp, s_pp


def _nodes(shape: _Torus, th: np.ndarray, ph: np.ndarray, d_theta: float, d_phi: float,
           support_factor: float):
    p0, s_t, s_p, s_tt, s_tp, s_pp = shape.derivatives(th, ph)
    normal = np.cross(s_t, s_p)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    jac = np.stack([s_t, s_p], axis=2)  # (k, 3, 2)
    gram = np.einsum("kia,kib->kab", jac, jac)
    det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
    inv = np.stack([gram[:, 1, 1], -gram[:, 0, 1], -gram[:, 1, 0], gram[:, 0, 0]], -1).reshape(-1, 2, 2)
    pinv = np.einsum("kab,kib->kai", inv / det[:, None, None], jac)  # (k, 2, 3)
    second = np.empty((len(th), 2, 2))
    second[:, 0, 0] = np.einsum("ki,ki->k", s_tt, normal)
    second[:, 0, 1] = second[:, 1, 0] = np.einsum("ki,ki->k", s_tp, normal)
    second[:, 1, 1] = np.einsum("ki,ki->k", s_pp, normal)
    shape3 = np.einsum("kai,kab,kbj->kij", pinv, second, pinv)

    # Support: reach the patch corners and edge midpoints with margin.
    off = np.array([-0.5, 0.0, 0.5])
    ot, op = np.meshgrid(off * d_theta, off * d_phi, indexing="ij")
    rim = shape.point(th[:, None] + ot.ravel(), ph[:, None] + op.ravel())
    radius = support_factor * np.linalg.norm(rim - p0[:, None, :], axis=2).max(axis=1)

    coeffs = np.zeros((len(th), 20))
    coeffs[:, 1:4] = normal
    half_r = -0.5 * radius
    coeffs[:, 4] = half_r * shape3[:, 0, 0]
    coeffs[:, 5] = half_r * shape3[:, 1, 1]
    coeffs[:, 6] = half_r * shape3[:, 2, 2]
    coeffs[:, 7] = -radius * shape3[:, 0, 1]
    coeffs[:, 8] = -radius * shape3[:, 1, 2]
    coeffs[:, 9] = -radius * shape3[:, 0, 2]

    # Error: true surface points inside the support, separable parameter grid.
    g = (np.linspace(-0.5, 0.5, _ERROR_GRID) * _ERROR_SPAN)
    pts = shape.point(th[:, None, None] + g[None, :, None] * d_theta, ph[:, None, None] + g[None, None, :] * d_phi)
    # The kernel's first-order distance |g| / |grad g| in model units; the
    # coefficients as per-node columns broadcast over the (G, G) grid.
    x = [pts[..., i] - p0[:, i, None, None] for i in range(3)]
    u = np.stack(x, axis=-1) / radius[:, None, None, None]
    columns = [c[:, None, None] for c in coefficient_columns(coeffs)]
    dist = distance_estimate(columns, u, radius[:, None, None])
    inside = x[0] * x[0] + x[1] * x[1] + x[2] * x[2] < (radius * radius)[:, None, None]
    errors = np.where(inside, dist, 0.0).reshape(len(th), -1).max(axis=1)
    return p0, radius, coeffs, errors
