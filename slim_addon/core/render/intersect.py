"""Per (node, ray) pair: the roots of the node's own primitive on the ray.

Steps 1-5 of docs/RENDERING.md, vectorized over rows of pairs.  Everything
happens in the node's radius-scaled frame, re-centred on the ray's point
closest to the node centre, so every quantity is O(1):

    o' = (o - c) / r,  s0 = -(o' . d),  m = o' + s0 d,  q = |m|^2
    u(s) = m + s d,  s in [-h, h],  h = sqrt(1 - q),  t = r (s0 + s)
    p(s) = g(m + s d) = p0 + p1 s + p2 s^2 + p3 s^3

The root finders are deliberately plain (a stable quadratic, and for cubics
a split at the critical points followed by a safeguarded Newton/bisection
with a fixed iteration budget) so that gpu_shaders/ can mirror them line by
line; `CUBIC_ITERATIONS` is that budget.

Arrays of pairs are (P, k); the functions read them column by column, so
column-major ones (`a_t.T` of a C-ordered (k, P) array) are the fast layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.polynomial import gradient, ray_polynomial
from .options import CUBIC_ITERATIONS  # one budget for the CPU and the GPU (options.py says why 64)

MAX_ROOTS = 3


@dataclass
class LocalRays:
    """Each pair's ray in its node's frame (step 1-2)."""

    s0: np.ndarray  # (P,) ray parameter of the point closest to the centre, local units
    m: np.ndarray  # (P, 3) that point, local coordinates
    q: np.ndarray  # (P,) |m|^2; the ray meets the support iff q < 1
    h: np.ndarray  # (P,) half-length of the chord, sqrt(max(1 - q, 0))


@dataclass
class LocalRoots:
    """Roots of p(s) in [-h, h], ascending, NaN where absent (step 4), and
    which of them count (step 5)."""

    s: np.ndarray  # (P, 3)
    accepted: np.ndarray  # (P, 3) bool
    poly: np.ndarray  # (P, 4) p0..p3


def local_rays(centers: np.ndarray, radii: np.ndarray, origins: np.ndarray, dirs: np.ndarray) -> LocalRays:
    """Steps 1-2 for paired rows: node centres (P,3), radii (P,), ray
    origins (P,3) and unit directions (P,3)."""
    ox = (origins[:, 0] - centers[:, 0]) / radii
    oy = (origins[:, 1] - centers[:, 1]) / radii
    oz = (origins[:, 2] - centers[:, 2]) / radii
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    s0 = -(ox * dx + oy * dy + oz * dz)
    m = np.stack([ox + s0 * dx, oy + s0 * dy, oz + s0 * dz])
    q = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    h = np.sqrt(np.maximum(1.0 - q, 0.0))
    return LocalRays(s0, m.T, q, h)


def ray_coefficients(coeffs: np.ndarray, degrees: np.ndarray, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Step 3: (P, 4) Taylor coefficients of g(m + s d) (polynomial.ray_polynomial).
    Rows of degree <= 2 skip the cubic terms (their cubic part is zero by
    construction; `coeffs` may then have just 10 columns)."""
    cubic = degrees >= 3
    if not cubic.any():
        return ray_polynomial(_quadric_columns(coeffs), m, d)
    if cubic.all():
        return ray_polynomial(coeffs, m, d)
    out = np.empty((4, len(coeffs))).T
    out[cubic] = ray_polynomial(coeffs[cubic], m[cubic], d[cubic])
    low = ~cubic
    out[low] = ray_polynomial(_quadric_columns(coeffs[low]), m[low], d[low])
    return out


def node_gradient(coeffs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """grad g(u) (P, 3) for paired rows; `coeffs` (P, 10) for quadric-only
    rows or (P, 20).  polynomial.gradient under the name of its GLSL twin
    (slim_intersect.glsl)."""
    return gradient(coeffs, u)


def _quadric_columns(k: np.ndarray) -> list[np.ndarray]:
    return [k[:, j] for j in range(10)]


def poly_value(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """p(s) by Horner; p (..., 4) broadcasts against s."""
    return ((p[..., 3] * s + p[..., 2]) * s + p[..., 1]) * s + p[..., 0]


def poly_slope(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """p'(s) = p1 + 2 p2 s + 3 p3 s^2."""
    return (3 * p[..., 3] * s + 2 * p[..., 2]) * s + p[..., 1]


def stable_quadratic(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Real roots of a s^2 + b s + c (a != 0), NaN where there are none:
    qq = -(b + sign(b) sqrt(disc)) / 2 (sign(0) = +1), roots qq / a and
    c / qq (the latter NaN when qq == 0, where qq / a = 0 is the double root)."""
    disc = b * b - 4 * a * c
    real = disc >= 0
    sq = np.sqrt(np.where(real, disc, 0.0))
    qq = -0.5 * (b + np.where(b >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r1 = np.where(real, qq / a, np.nan)
        r2 = np.where(real & (qq != 0), c / qq, np.nan)
    return r1, r2


def solve_ray_roots(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Step 4: roots of p (P, 4) in [-h, h] (P,), (P, 3) ascending, NaN
    where absent.  The case split is on the coefficients' values (p3 != 0
    cubic, else p2 != 0 quadratic, else p1 != 0 linear, else no root)."""
    n = len(p)
    roots = np.full((MAX_ROOTS, n), np.nan).T
    p0, p1, p2, p3 = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    cubic = p3 != 0
    quad = ~cubic & (p2 != 0)
    lin = ~cubic & ~quad & (p1 != 0)

    if quad.any():
        r1, r2 = stable_quadratic(p2[quad], p1[quad], p0[quad])
        roots[quad, 0] = r1
        roots[quad, 1] = r2
    if lin.any():
        roots[lin, 0] = -p0[lin] / p1[lin]
    if cubic.any():
        roots[cubic] = _cubic_roots(p[cubic], h[cubic])

    hh = h[:, None]
    with np.errstate(invalid="ignore"):
        outside = ~((roots >= -hh) & (roots <= hh))
    roots[outside] = np.nan
    roots.sort(axis=1)  # NaN sorts last
    return roots


def _cubic_roots(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Roots of cubics in [-h, h]: split at the critical points (roots of
    p') into three monotone pieces [-h, b1], (b1, b2], (b2, h] (empty pieces
    have zero length), and refine each bracketed root.  Piece 0 is closed so
    a root at -h counts once; the others are open on the left so a root on a
    shared breakpoint (e.g. a tangent double root) is not counted twice."""
    n = len(p)
    c1, c2 = stable_quadratic(3 * p[:, 3], 2 * p[:, 2], p[:, 1])
    c2 = np.where(np.isnan(c2), c1, c2)  # a double critical point
    lo_c = np.fmin(c1, c2)
    hi_c = np.fmax(c1, c2)
    none = np.isnan(lo_c)  # p' has no real root: p is monotone
    b1 = np.where(none, h, np.clip(lo_c, -h, h))
    b2 = np.where(none, h, np.clip(hi_c, -h, h))

    a = np.stack([-h, b1, b2], axis=1)
    b = np.stack([b1, b2, h], axis=1)
    pp = p[:, None, :]
    fa = poly_value(pp, a)
    fb = poly_value(pp, b)
    changes = ((fa <= 0) & (fb >= 0)) | ((fa >= 0) & (fb <= 0))
    changes[:, 1:] &= fa[:, 1:] != 0  # left-open pieces
    changes &= a <= b

    roots = np.full((n, 3), np.nan)
    at_a = changes & (fa == 0)
    at_b = changes & ~at_a & (fb == 0)
    roots[at_a] = a[at_a]
    roots[at_b] = b[at_b]
    inner = changes & ~at_a & ~at_b
    if inner.any():
        rows = np.nonzero(inner)[0]
        roots[inner] = bracketed_newton(p[rows], a[inner], b[inner], fa[inner] < 0)
    return roots


def bracketed_newton(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, lo_negative: np.ndarray,
                     iterations: int = CUBIC_ITERATIONS) -> np.ndarray:
    """The root of p (K, 4) in (lo, hi) where p changes sign and is
    monotone.  Each step shrinks the bracket to the side that keeps the sign
    change, then takes the Newton step if it stays inside the bracket and at
    most halves the previous step, otherwise bisects (rtsafe).  A converged
    root is a fixed point, so stopping once nothing moves gives what the
    fixed-count loop (the GPU's) gives."""
    lo = lo.copy()
    hi = hi.copy()
    x = 0.5 * (lo + hi)
    step_prev = hi - lo
    for _ in range(iterations):
        f = poly_value(p, x)
        df = poly_slope(p, x)
        zero = f == 0
        same_as_lo = (f < 0) == lo_negative
        lo = np.where(zero | same_as_lo, x, lo)
        hi = np.where(zero | ~same_as_lo, x, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = x - f / df
            newton_ok = (xn >= lo) & (xn <= hi) & (np.abs(xn - x) <= 0.5 * step_prev)
        x_new = np.where(zero, x, np.where(newton_ok, xn, 0.5 * (lo + hi)))
        step_prev = np.abs(x_new - x)
        moved = x_new != x
        x = x_new
        if not moved.any():
            break
    return x


def intersect_local(coeffs: np.ndarray, degrees: np.ndarray, m: np.ndarray, d: np.ndarray, h: np.ndarray,
                    s_min: np.ndarray | float = -np.inf, s_max: np.ndarray | float = np.inf,
                    cull_backfaces: bool = False) -> LocalRoots:
    """Steps 3-5 for paired rows (node coefficients (P, 20) and degrees (P,),
    local ray m (P, 3), d (P, 3), h (P,)).  A root is accepted when
    s_min <= s <= s_max (the caller's depth range mapped to s) and, with
    back-face culling, the ray enters the solid there (p'(s) <= 0)."""
    p = ray_coefficients(coeffs, degrees, m, d)
    s = solve_ray_roots(p, h)
    s_min = np.broadcast_to(np.asarray(s_min, dtype=np.float64), h.shape)[:, None]
    s_max = np.broadcast_to(np.asarray(s_max, dtype=np.float64), h.shape)[:, None]
    with np.errstate(invalid="ignore"):
        accepted = (s >= s_min) & (s <= s_max)
        if cull_backfaces:
            accepted &= poly_slope(p[:, None, :], s) <= 0
    return LocalRoots(s, accepted, p)
