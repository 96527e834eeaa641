"""Local implicit polynomials of SLIM nodes (degrees 1-3), vectorized.

Every node i carries a polynomial g_i(u) in *local, radius-scaled*
coordinates u = (x - c_i) / r_i, so |u| <= 1 inside the support sphere and
the coefficients are O(1).  The node's surface is g_i(u) = 0; g < 0 is the
inside of the solid for oriented models, and grad g points outwards.

Coefficients are stored in a fixed (N, 20) float64 array, in this monomial
order (u = (x, y, z) here), zero past the node's degree:

    index  0     : 1
    index  1-3   : x, y, z
    index  4-9   : xx, yy, zz, xy, yz, zx
    index 10-19  : xxx, yyy, zzz, xxy, xxz, yyx, yyz, zzx, zzy, xyz

So a degree-d node uses the first N_COEFFS[d] = 4, 10 or 20 entries.
"""

from __future__ import annotations

import numpy as np

N_MONOMIALS = 20
N_COEFFS = {1: 4, 2: 10, 3: 20}

# Exponents (ex, ey, ez) of each monomial, in storage order.
MONOMIAL_EXPONENTS = np.array(
    [
        (0, 0, 0),
        (1, 0, 0), (0, 1, 0), (0, 0, 1),
        (2, 0, 0), (0, 2, 0), (0, 0, 2), (1, 1, 0), (0, 1, 1), (1, 0, 1),
        (3, 0, 0), (0, 3, 0), (0, 0, 3), (2, 1, 0), (2, 0, 1),
        (1, 2, 0), (0, 2, 1), (1, 0, 2), (0, 1, 2), (1, 1, 1),
    ],
    dtype=np.int64,
)
MONOMIAL_NAMES = (
    "1", "x", "y", "z", "xx", "yy", "zz", "xy", "yz", "zx",
    "xxx", "yyy", "zzz", "xxy", "xxz", "yyx", "yyz", "zzx", "zzy", "xyz",
)
MONOMIAL_DEGREE = MONOMIAL_EXPONENTS.sum(axis=1)


def monomial_basis(u: np.ndarray) -> np.ndarray:
    """All 20 monomials at points u (..., 3) -> (..., 20)."""
    u = np.asarray(u, dtype=np.float64)
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    one = np.ones_like(x)
    return np.stack(
        [
            one, x, y, z,
            x * x, y * y, z * z, x * y, y * z, z * x,
            x * x * x, y * y * y, z * z * z, x * x * y, x * x * z,
            y * y * x, y * y * z, z * z * x, z * z * y, x * y * z,
        ],
        axis=-1,
    )


def monomial_gradient_basis(u: np.ndarray) -> np.ndarray:
    """d(monomial)/du at points u (..., 3) -> (..., 3, 20)."""
    u = np.asarray(u, dtype=np.float64)
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    o = np.zeros_like(x)
    i = np.ones_like(x)
    dx = [o, i, o, o, 2 * x, o, o, y, o, z,
          3 * x * x, o, o, 2 * x * y, 2 * x * z, y * y, o, z * z, o, y * z]
    dy = [o, o, i, o, o, 2 * y, o, x, z, o,
          o, 3 * y * y, o, x * x, o, 2 * x * y, 2 * y * z, o, z * z, x * z]
    dz = [o, o, o, i, o, o, 2 * z, o, y, x,
          o, o, 3 * z * z, o, x * x, o, y * y, 2 * x * z, 2 * y * z, x * y]
    return np.stack([np.stack(dx, -1), np.stack(dy, -1), np.stack(dz, -1)], axis=-2)


def evaluate(coeffs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """g(u) for paired rows: coeffs (..., 20), u (..., 3) -> (...)."""
    return np.einsum("...k,...k->...", monomial_basis(u), coeffs)


def gradient(coeffs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """grad_u g(u) for paired rows: coeffs (..., 20), u (..., 3) -> (..., 3).

    This is the gradient in local units; the world gradient is this / r."""
    k = np.asarray(coeffs, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    gx = (k[..., 1] + 2 * k[..., 4] * x + k[..., 7] * y + k[..., 9] * z
          + 3 * k[..., 10] * x * x + 2 * k[..., 13] * x * y + 2 * k[..., 14] * x * z
          + k[..., 15] * y * y + k[..., 17] * z * z + k[..., 19] * y * z)
    gy = (k[..., 2] + 2 * k[..., 5] * y + k[..., 7] * x + k[..., 8] * z
          + 3 * k[..., 11] * y * y + k[..., 13] * x * x + 2 * k[..., 15] * x * y
          + 2 * k[..., 16] * y * z + k[..., 18] * z * z + k[..., 19] * x * z)
    gz = (k[..., 3] + 2 * k[..., 6] * z + k[..., 8] * y + k[..., 9] * x
          + 3 * k[..., 12] * z * z + k[..., 14] * x * x + k[..., 16] * y * y
          + 2 * k[..., 17] * x * z + 2 * k[..., 18] * y * z + k[..., 19] * x * y)
    return np.stack([gx, gy, gz], axis=-1)


def ray_polynomial(coeffs: np.ndarray, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Restrict g to the line u(s) = m + s d: returns (..., 4) = (p0, p1, p2, p3)
    with g(m + s d) = p0 + p1 s + p2 s^2 + p3 s^3 exactly (Taylor at m).

    Callers pass m = the point of the ray closest to the node centre (|m| <= 1
    inside the support) and a unit d, so s is in [-h, h], h = sqrt(1 - |m|^2),
    and every coefficient is O(1): this is what keeps float32 well conditioned.
    """
    k = np.asarray(coeffs, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    x, y, z = m[..., 0], m[..., 1], m[..., 2]
    a, b, c = d[..., 0], d[..., 1], d[..., 2]
    p0 = evaluate(k, m)
    p1 = np.einsum("...i,...i->...", gradient(k, m), d)
    hxx = 2 * k[..., 4] + 6 * k[..., 10] * x + 2 * k[..., 13] * y + 2 * k[..., 14] * z
    hyy = 2 * k[..., 5] + 6 * k[..., 11] * y + 2 * k[..., 15] * x + 2 * k[..., 16] * z
    hzz = 2 * k[..., 6] + 6 * k[..., 12] * z + 2 * k[..., 17] * x + 2 * k[..., 18] * y
    hxy = k[..., 7] + 2 * k[..., 13] * x + 2 * k[..., 15] * y + k[..., 19] * z
    hyz = k[..., 8] + 2 * k[..., 16] * y + 2 * k[..., 18] * z + k[..., 19] * x
    hzx = k[..., 9] + 2 * k[..., 14] * x + 2 * k[..., 17] * z + k[..., 19] * y
    p2 = 0.5 * (hxx * a * a + hyy * b * b + hzz * c * c) + hxy * a * b + hyz * b * c + hzx * c * a
    # The third directional derivative / 6 is the cubic part evaluated at d.
    p3 = (k[..., 10] * a * a * a + k[..., 11] * b * b * b + k[..., 12] * c * c * c
          + k[..., 13] * a * a * b + k[..., 14] * a * a * c + k[..., 15] * b * b * a
          + k[..., 16] * b * b * c + k[..., 17] * c * c * a + k[..., 18] * c * c * b
          + k[..., 19] * a * b * c)
    return np.stack([p0, p1, p2, p3], axis=-1)


def scale_factors(r: np.ndarray) -> np.ndarray:
    """Per-monomial factors r^deg: coefficients in unscaled local coordinates
    (x - c) times these give the radius-scaled ones (g(u) = f(r u))."""
    r = np.asarray(r, dtype=np.float64)
    return r[..., None] ** MONOMIAL_DEGREE


def distance_estimate(coeffs: np.ndarray, u: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """First-order (Taubin) distance |g| / |grad g| to the node's zero set, in
    model units (local distance times r).  Infinite where grad g = 0."""
    g = evaluate(coeffs, u)
    gn = np.linalg.norm(gradient(coeffs, u), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.abs(g) / gn
    dist = np.where(gn > 0, dist, np.inf)
    return dist * np.asarray(radius, dtype=np.float64)
