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

One kernel owns the formulas: `evaluate_jet` gives g, grad g and (on
request) the Hessian of rows of polynomials, term by term on coefficient
*columns*; `evaluate`, `gradient`, `ray_polynomial` and `distance_estimate`
are thin views of it.  `monomial_basis` / `monomial_gradient_basis` are the
same polynomials as a design matrix (what least squares needs): basis @ k
equals the kernel's value, and tests/test_polynomial.py holds the two to
each other.

Coefficients may be given as an array (..., C) or as a sequence of C
per-row columns (each broadcasting against u[..., 0]), C = 4, 10 or 20;
the kernel computes only the terms of those C columns, so quadric-only
rows (`coefficient_columns` trims them) never touch the cubic terms and no
(P, 20) temporaries are built.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """All 20 monomials at points u (..., 3) -> (..., 20): the design matrix
    of the least-squares fit (monomial_basis(u) @ k == evaluate(k, u))."""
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
    """d(monomial)/du at points u (..., 3) -> (..., 3, 20): the design matrix
    of gradient constraints (its contraction with k == gradient(k, u))."""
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


# ---------------------------------------------------------------- the kernel
@dataclass(frozen=True)
class PolynomialJet:
    """g and its derivatives at rows of points, one array per component, of
    the broadcast shape of the coefficient columns and u[..., 0].

    `value` is None when not asked for; `dx, dy, dz` (grad g) are None for
    order 0; the Hessian entries `hxx, hyy, hzz, hxy, hyz, hzx` are None
    below order 2.  All are in local (radius-scaled) units: the world
    gradient is grad / r, the Hessian / r^2.  Treat them as read-only: the
    constant ones (a linear set's gradient, a quadric set's Hessian) are the
    coefficient columns themselves or computed from them alone, so they have
    the columns' shape and broadcast against the rest; `gradient` and
    `hessian` broadcast them."""

    value: np.ndarray | None
    dx: np.ndarray | None = None
    dy: np.ndarray | None = None
    dz: np.ndarray | None = None
    hxx: np.ndarray | None = None
    hyy: np.ndarray | None = None
    hzz: np.ndarray | None = None
    hxy: np.ndarray | None = None
    hyz: np.ndarray | None = None
    hzx: np.ndarray | None = None

    @property
    def gradient(self) -> np.ndarray:
        """(..., 3) stacked grad g (component-major in memory: (P, 3) arrays
        are column-major, the layout column-wise readers want)."""
        return np.moveaxis(np.stack(np.broadcast_arrays(self.dx, self.dy, self.dz)), 0, -1)

    @property
    def gradient_norm2(self) -> np.ndarray:
        """|grad g|^2."""
        return self.dx * self.dx + self.dy * self.dy + self.dz * self.dz

    @property
    def hessian(self) -> np.ndarray:
        """(..., 3, 3) stacked Hessian (symmetric)."""
        h = np.broadcast_arrays(self.hxx, self.hxy, self.hzx, self.hyy, self.hyz, self.hzz)
        xx, xy, zx, yy, yz, zz = h
        rows = [[xx, xy, zx], [xy, yy, yz], [zx, yz, zz]]
        return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def coefficient_columns(coeffs: np.ndarray) -> tuple[np.ndarray, ...]:
    """The columns of coeffs (..., 20) that can be non-zero: 4 when every
    row is linear, 10 when none has a cubic term, else 20 (views, no copy).
    This is the one data-dependent trim; the kernel itself computes exactly
    the terms of the columns it is given."""
    k = np.asarray(coeffs, dtype=np.float64)
    used = 20 if np.any(k[..., 10:20]) else 10 if np.any(k[..., 4:10]) else 4
    return tuple(k[..., j] for j in range(used))


def evaluate_jet(coeffs, u: np.ndarray, order: int = 1, with_value: bool = True) -> PolynomialJet:
    """g(u), and with order >= 1 grad g, with order 2 the Hessian, for rows
    of polynomials: the one place their formulas are written.

    coeffs: an array (..., C) or a sequence of C columns, C in (4, 10, 20),
        in the storage order of this module; a sequence must hold float64
        arrays that broadcast against u[..., 0] (e.g. (P,) per-pair columns,
        or (N, 1) against u (N, S, 3)).  Only the terms of the C columns are
        computed: pass 10 for quadrics (see coefficient_columns).
    u: (..., 3) local points.
    order: 0, 1 or 2, the highest derivative wanted.
    with_value: False skips g itself (value None) when only derivatives
        are wanted.

    Quadric terms are evaluated as g = k0 + (b + A u) . u, grad g = b + 2 A u
    (b = k1..3, A symmetric from k4..9 with half the cross coefficients off
    the diagonal): A u serves both, the fewest operations per row."""
    k = _columns(coeffs)
    n = len(k)
    if n not in (4, 10, 20):
        raise ValueError(f"polynomial coefficients need 4, 10 or 20 columns, got {n}")
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, got {order}")
    u = np.asarray(u, dtype=np.float64)
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    if n == 4:
        g = k[0] + k[1] * x + k[2] * y + k[3] * z if with_value or order == 0 else None
        if order == 0:
            return PolynomialJet(g)
        if order == 1:
            return PolynomialJet(g, k[1], k[2], k[3])
        zero = np.zeros(np.broadcast_shapes(np.shape(k[1]), x.shape))
        return PolynomialJet(g, k[1], k[2], k[3], zero, zero, zero, zero, zero, zero)
    ax = k[4] * x + 0.5 * (k[7] * y + k[9] * z)  # (A u)_x
    ay = k[5] * y + 0.5 * (k[7] * x + k[8] * z)
    az = k[6] * z + 0.5 * (k[8] * y + k[9] * x)
    cubic = n == 20
    if cubic:
        xx, yy, zz, xy, yz, zx = x * x, y * y, z * z, x * y, y * z, z * x
    g = None
    if with_value or order == 0:
        g = k[0] + (k[1] + ax) * x + (k[2] + ay) * y + (k[3] + az) * z
        if cubic:
            g = g + _cubic_form(k, x, y, z, xx, yy, zz, xy)
    if order == 0:
        return PolynomialJet(g)
    gx = k[1] + 2 * ax
    gy = k[2] + 2 * ay
    gz = k[3] + 2 * az
    if cubic:
        gx = gx + (3 * k[10] * xx + 2 * k[13] * xy + 2 * k[14] * zx + k[15] * yy + k[17] * zz + k[19] * yz)
        gy = gy + (3 * k[11] * yy + k[13] * xx + 2 * k[15] * xy + 2 * k[16] * yz + k[18] * zz + k[19] * zx)
        gz = gz + (3 * k[12] * zz + k[14] * xx + k[16] * yy + 2 * k[17] * zx + 2 * k[18] * yz + k[19] * xy)
    if order == 1:
        return PolynomialJet(g, gx, gy, gz)
    hxx, hyy, hzz, hxy, hyz, hzx = 2 * k[4], 2 * k[5], 2 * k[6], k[7], k[8], k[9]
    if cubic:
        hxx = hxx + 6 * k[10] * x + 2 * k[13] * y + 2 * k[14] * z
        hyy = hyy + 6 * k[11] * y + 2 * k[15] * x + 2 * k[16] * z
        hzz = hzz + 6 * k[12] * z + 2 * k[17] * x + 2 * k[18] * y
        hxy = hxy + 2 * k[13] * x + 2 * k[15] * y + k[19] * z
        hyz = hyz + 2 * k[16] * y + 2 * k[18] * z + k[19] * x
        hzx = hzx + 2 * k[14] * x + 2 * k[17] * z + k[19] * y
    return PolynomialJet(g, gx, gy, gz, hxx, hyy, hzz, hxy, hyz, hzx)


def _columns(coeffs):
    if isinstance(coeffs, (list, tuple)):
        return coeffs
    k = np.asarray(coeffs, dtype=np.float64)
    return [k[..., j] for j in range(k.shape[-1])]


def _quadratic_form(k, x, y, z):
    """The homogeneous quadratic part sum_{4 <= j < 10} k_j m_j at (x, y, z)."""
    return k[4] * x * x + k[5] * y * y + k[6] * z * z + k[7] * x * y + k[8] * y * z + k[9] * z * x


def _cubic_form(k, x, y, z, xx, yy, zz, xy):
    """The homogeneous cubic part sum_{j >= 10} k_j m_j at (x, y, z)."""
    return (k[10] * xx * x + k[11] * yy * y + k[12] * zz * z + k[13] * xx * y + k[14] * xx * z
            + k[15] * yy * x + k[16] * yy * z + k[17] * zz * x + k[18] * zz * y + k[19] * xy * z)


# ---------------------------------------------------------------- views of the kernel
def evaluate(coeffs, u: np.ndarray) -> np.ndarray:
    """g(u) for paired rows: coeffs (..., C) or C columns, u (..., 3) -> (...)."""
    return evaluate_jet(coeffs, u, order=0).value


def gradient(coeffs, u: np.ndarray) -> np.ndarray:
    """grad_u g(u) for paired rows: coeffs (..., C) or C columns, u (..., 3) -> (..., 3).

    This is the gradient in local units; the world gradient is this / r."""
    return evaluate_jet(coeffs, u, order=1, with_value=False).gradient


def ray_polynomial(coeffs, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Restrict g to the line u(s) = m + s d: returns (..., 4) = (p0, p1, p2, p3)
    with g(m + s d) = p0 + p1 s + p2 s^2 + p3 s^3 exactly (Taylor at m):
    p0 = g(m), p1 = grad g . d, p2 = d.H.d / 2 and p3 (the third directional
    derivative / 6) is the cubic part evaluated at d.  Without cubic columns
    p2 is the quadratic part at d (H is constant) and p3 = 0.

    Callers pass m = the point of the ray closest to the node centre (|m| <= 1
    inside the support) and a unit d, so s is in [-h, h], h = sqrt(1 - |m|^2),
    and every coefficient is O(1): this is what keeps float32 well conditioned.
    The result is laid out (4, ...) in memory (column-major for 2-D), the
    fast layout for readers that take it column by column.
    """
    k = _columns(coeffs)
    d = np.asarray(d, dtype=np.float64)
    a, b, c = d[..., 0], d[..., 1], d[..., 2]
    cubic = len(k) == 20
    jet = evaluate_jet(k, m, order=2 if cubic else 1)
    out = np.empty((4,) + np.broadcast_shapes(jet.value.shape, a.shape))
    out[0] = jet.value
    out[1] = jet.dx * a + jet.dy * b + jet.dz * c
    if cubic:
        out[2] = (0.5 * (jet.hxx * a * a + jet.hyy * b * b + jet.hzz * c * c)
                  + jet.hxy * a * b + jet.hyz * b * c + jet.hzx * c * a)
        out[3] = _cubic_form(k, a, b, c, a * a, b * b, c * c, a * b)
    else:
        out[2] = _quadratic_form(k, a, b, c) if len(k) == 10 else 0.0
        out[3] = 0.0
    return np.moveaxis(out, 0, -1)


def scale_factors(r: np.ndarray) -> np.ndarray:
    """Per-monomial factors r^deg: coefficients in unscaled local coordinates
    (x - c) times these give the radius-scaled ones (g(u) = f(r u))."""
    r = np.asarray(r, dtype=np.float64)
    return r[..., None] ** MONOMIAL_DEGREE


def distance_estimate(coeffs: np.ndarray, u: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """First-order (Taubin) distance |g| / |grad g| to the node's zero set, in
    model units (local distance times r).  Infinite where grad g = 0."""
    jet = evaluate_jet(coeffs, u, order=1)
    g = jet.value
    gn = np.sqrt(jet.gradient_norm2)
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.abs(g) / gn
    dist = np.where(gn > 0, dist, np.inf)
    return dist * np.asarray(radius, dtype=np.float64)
