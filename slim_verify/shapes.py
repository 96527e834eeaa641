"""Analytic shapes: SLIM models built directly from them, and synthetic scans.

Builders (each returns a validated SlimModel with a real hierarchy, nodes
stored level by level, `errors` filled with the measured max deviation):

    sphere(center, radius, n_nodes)       exact: every node is the global sphere
    ellipsoid(center, axes, n_nodes)      exact: every node is the global ellipsoid
    torus(center, major, minor, n_nodes)  approximate: a quartic, so each node is
                                          the weighted least-squares quadric of
                                          the torus function in its support
    plane_patches(patches, cells)         degree-1 nodes on planar rectangles

`n_nodes` is the number of leaves; coarser levels hold about a quarter of
the nodes of the level below them, plus the roots.  Scans:

    sample_scan(shape, n_points, noise, seed) -> (points, normals)

samples the shape's true surface uniformly by area and adds isotropic
Gaussian noise of standard deviation `noise` (model units) to the points;
the normals are the exact unit normals at the clean points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from slim_addon.core.errors import SlimInputError
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_MONOMIALS, monomial_basis
from slim_addon.core.model.projection import project_local

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
SUPPORT_FACTOR = 1.5  # support radius / distance to the 6th nearest same-level node
NEIGHBOUR_RANK = 6
# The error oracle's projections onto a node's zero set (local units): a
# foot within 1e-10 of the radius is polished by one more Newton step, so
# exact nodes measure round-off (tests/test_shapes.py bounds them by 1e-12)
# and every deviation measured is the fit's, not the projector's; a point
# with |grad g| <= 1e-12 has no usable foot and counts as a failed projection.
TRUTH_TOLERANCE = 1e-10
TRUTH_STEPS = 12
TRUTH_MIN_GRADIENT = 1e-12
CHUNK = 1024  # rows per block in brute-force neighbour searches (bounds memory)


# ====================================================================== shapes
class Shape:
    """An analytic closed or open surface.  Subclasses give exact closest
    points and normals, uniform area sampling and a quasi-uniform lattice."""

    name = "shape"

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def normal_at(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def distance(self, x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(x, dtype=np.float64) - self.closest_point(x), axis=-1)

    def params(self) -> dict:
        raise NotImplementedError


@dataclass
class Sphere(Shape):
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    name = "sphere"

    def __post_init__(self):
        self.c = _vec3(self.center, "sphere center")
        self.radius = _positive(self.radius, "sphere radius")

    def quadric(self):
        """(A, b, k) with F(x) = x.A.x + b.x + k, negative inside."""
        return np.eye(3), -2.0 * self.c, float(self.c @ self.c - self.radius ** 2)

    def closest_point(self, x):
        d = np.asarray(x, dtype=np.float64) - self.c
        return self.c + self.radius * _unit(d, fallback=np.array([0.0, 0.0, 1.0]))  # centre: any point

    def normal_at(self, p):
        return _unit(np.asarray(p, dtype=np.float64) - self.c, fallback=np.array([0.0, 0.0, 1.0]))

    def sample(self, n, rng):
        s = _unit(rng.standard_normal((n, 3)))
        return self.c + self.radius * s, s

    def lattice(self, n):
        return self.c + self.radius * fibonacci_sphere(n)

    def params(self):
        return {"center": self.c.tolist(), "radius": self.radius}


@dataclass
class Ellipsoid(Shape):
    center: tuple = (0.0, 0.0, 0.0)
    axes: tuple = (1.0, 0.7, 0.5)
    name = "ellipsoid"

    def __post_init__(self):
        self.c = _vec3(self.center, "ellipsoid center")
        self.a = _vec3(self.axes, "ellipsoid axes")
        if np.any(self.a <= 0):
            raise SlimInputError(f"ellipsoid axes must be > 0, got {self.axes!r}")

    def quadric(self):
        inv2 = 1.0 / self.a ** 2
        return np.diag(inv2), -2.0 * self.c * inv2, float(np.sum(self.c ** 2 * inv2) - 1.0)

    def closest_point(self, x):
        """Exact closest point (Eberly): solve sum (a_i y_i / (t + a_i^2))^2 = 1
        for t by bisection, vectorized over points."""
        y = np.asarray(x, dtype=np.float64) - self.c
        a2 = self.a ** 2
        # The centre itself: the ends of the shortest axis are closest.
        centre = np.linalg.norm(y, axis=-1) <= 1e-12 * self.a.min()
        y = np.where(centre[..., None], np.eye(3)[np.argmin(self.a)] * self.a.min() * 1e-3, y)

        ay = [self.a[i] * y[..., i] for i in range(3)]

        def excess(t):
            with np.errstate(divide="ignore", invalid="ignore"):
                q = [ay[i] / (t + a2[i]) for i in range(3)]
                return q[0] * q[0] + q[1] * q[1] + q[2] * q[2] - 1.0

        lo = np.full(y.shape[:-1], -a2.min())
        hi = np.linalg.norm(y, axis=-1) * self.a.max()
        for _ in range(56):  # excess decreases in t on (-min a^2, inf)
            mid = 0.5 * (lo + hi)
            big = ~(excess(mid) <= 0)
            lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
        t = 0.5 * (lo + hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = a2 * y / (t[..., None] + a2)
        p = np.where(np.isfinite(p), p, 0.0)
        # Re-project onto the surface to clean up the last rounding.
        return self.c + p / np.sqrt(np.sum((p / self.a) ** 2, axis=-1, keepdims=True))

    def normal_at(self, p):
        return _unit((np.asarray(p, dtype=np.float64) - self.c) / self.a ** 2)

    def sample(self, n, rng):
        # Map the unit sphere; accept by the area element abc |s / a|.
        def draw(m):
            s = _unit(rng.standard_normal((m, 3)))
            return s, np.linalg.norm(s / self.a, axis=-1)

        s = _rejection(draw, 1.0 / self.a.min(), n, rng)
        p = self.c + self.a * s
        return p, self.normal_at(p)

    def lattice(self, n):
        return self.c + self.a * fibonacci_sphere(n)

    def params(self):
        return {"center": self.c.tolist(), "axes": self.a.tolist()}


@dataclass
class Torus(Shape):
    """Torus around the z axis through `center`: major radius R (centre to
    tube centre), minor radius a (tube)."""

    center: tuple = (0.0, 0.0, 0.0)
    major: float = 1.0
    minor: float = 0.4
    name = "torus"

    def __post_init__(self):
        self.c = _vec3(self.center, "torus center")
        self.major = _positive(self.major, "torus major radius")
        self.minor = _positive(self.minor, "torus minor radius")
        if not self.minor < self.major:
            raise SlimInputError(f"torus minor radius {self.minor} must be < major radius {self.major}")

    def function(self, x):
        """((rho - R)^2 + z^2 - a^2) / (2a): zero on the torus, negative inside,
        unit gradient on the surface, smooth away from the z axis.  This is the
        target the local quadrics are fitted to."""
        y = np.asarray(x, dtype=np.float64) - self.c
        rho = np.hypot(y[..., 0], y[..., 1])
        return ((rho - self.major) ** 2 + y[..., 2] ** 2 - self.minor ** 2) / (2 * self.minor)

    def _core_point(self, x):
        y = np.asarray(x, dtype=np.float64) - self.c
        ring = y.copy()
        ring[..., 2] = 0.0
        ring = _unit(ring, fallback=np.array([1.0, 0.0, 0.0]))
        return y, self.major * ring

    def closest_point(self, x):
        y, q = self._core_point(x)
        return self.c + q + self.minor * _unit(y - q, fallback=np.array([0.0, 0.0, 1.0]))

    def normal_at(self, p):
        y, q = self._core_point(p)
        return _unit(y - q, fallback=np.array([0.0, 0.0, 1.0]))

    def sample(self, n, rng):
        R, a = self.major, self.minor

        def draw(m):
            phi = rng.uniform(0, 2 * math.pi, m)
            return phi, R + a * np.cos(phi)

        phi = _rejection(draw, R + a, n, rng)
        theta = rng.uniform(0, 2 * math.pi, n)
        return self._point(theta, phi), self._normal(theta, phi)

    def lattice(self, n):
        """Rings of constant tube angle, nodes per ring proportional to the
        ring's length, alternate rings shifted by half a step."""
        R, a = self.major, self.minor
        rings = max(3, round(math.sqrt(n * a / R)))
        phi = 2 * math.pi * (np.arange(rings) + 0.5) / rings
        share = (R + a * np.cos(phi)) / (R * rings)
        counts = np.maximum(3, np.round(share * n)).astype(int)
        ring_id = np.repeat(np.arange(rings), counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        theta = 2 * math.pi * (within + 0.5 * (ring_id % 2)) / counts[ring_id]
        return self._point(theta, phi[ring_id])

    def core_lattice(self, n):
        """n points on the tube's centre circle."""
        theta = 2 * math.pi * np.arange(n) / n
        return self.c + self.major * np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=-1)

    def _point(self, theta, phi):
        rr = self.major + self.minor * np.cos(phi)
        return self.c + np.stack([rr * np.cos(theta), rr * np.sin(theta), self.minor * np.sin(phi)], axis=-1)

    def _normal(self, theta, phi):
        return np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=-1)

    def params(self):
        return {"center": self.c.tolist(), "major": self.major, "minor": self.minor}


@dataclass
class Blob(Shape):
    """A bumpy star-shaped surface x = rho(s) s (s on the unit sphere) with
    rho(s) = scale (1 + 0.15 (3 sz^2 - 1) + 0.12 (sx^3 - 3 sx sy^2) + 0.1 sx sy):
    varied curvature for fitting tests.  Sampling only (no exact closest point)."""

    center: tuple = (0.0, 0.0, 0.0)
    scale: float = 1.0
    name = "blob"

    def __post_init__(self):
        self.c = _vec3(self.center, "blob center")
        self.scale = _positive(self.scale, "blob scale")

    @staticmethod
    def _rho(s):
        x, y, z = s[..., 0], s[..., 1], s[..., 2]
        return 1 + 0.15 * (3 * z * z - 1) + 0.12 * (x ** 3 - 3 * x * y * y) + 0.1 * x * y

    @staticmethod
    def _rho_grad(s):
        x, y, z = s[..., 0], s[..., 1], s[..., 2]
        return np.stack([0.36 * (x * x - y * y) + 0.1 * y, -0.72 * x * y + 0.1 * x, 0.9 * z], axis=-1)

    def _surface_frame(self, s):
        """Surface point and unit normal above unit directions s, and the area
        element dA / dOmega."""
        rho = self._rho(s)
        g = self._rho_grad(s)
        tangential = g - np.sum(g * s, axis=-1, keepdims=True) * s
        grad_f = s - tangential / rho[..., None]  # grad(|x| - rho(x/|x|)) on the surface
        norm = np.linalg.norm(grad_f, axis=-1)
        return self.c + self.scale * rho[..., None] * s, grad_f / norm[..., None], rho ** 2 * norm

    def sample(self, n, rng):
        def draw(m):
            s = _unit(rng.standard_normal((m, 3)))
            return s, self._surface_frame(s)[2]

        s = _rejection(draw, 2.5, n, rng)  # max of rho^2 |grad f| is below 2.5
        p, nrm, _ = self._surface_frame(s)
        return p, nrm

    def params(self):
        return {"center": self.c.tolist(), "scale": self.scale}


@dataclass
class PlanePatches(Shape):
    """Planar rectangles o + s e1 + t e2 (s, t in [0, 1]); normal e1 x e2.
    The default set has no shared edges (a degree-1 node cannot bend round a
    crease): a unit square at z = 0, a smaller square hovering above its
    middle (occlusion, parallel planes) and a tilted ramp beside them, all
    facing up."""

    patches: list = field(default_factory=lambda: [
        ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((0.25, 0.25, 0.5), (0.5, 0.0, 0.0), (0.0, 0.5, 0.0)),
        ((1.3, 0.0, 0.0), (0.5, 0.0, 0.8), (0.0, 1.0, 0.0)),
    ])
    name = "plane_patches"

    def __post_init__(self):
        try:
            arr = np.asarray(self.patches, dtype=np.float64)
        except (TypeError, ValueError):
            raise SlimInputError("plane patches must be a list of (origin, edge1, edge2) triples") from None
        if arr.ndim != 3 or arr.shape[1:] != (3, 3) or not np.all(np.isfinite(arr)) or len(arr) == 0:
            raise SlimInputError("plane patches must be a non-empty list of (origin, edge1, edge2) triples "
                                 "of finite 3-vectors")
        self.o, self.e1, self.e2 = arr[:, 0], arr[:, 1], arr[:, 2]
        cross = np.cross(self.e1, self.e2)
        if np.any(np.linalg.norm(cross, axis=-1) <= 1e-12 * np.linalg.norm(self.e1, axis=-1)
                  * np.linalg.norm(self.e2, axis=-1)):
            raise SlimInputError("plane patch edges must not be parallel or zero")
        self.n = _unit(cross)
        self.area = np.linalg.norm(cross, axis=-1)

    def closest_point(self, x):
        x = np.asarray(x, dtype=np.float64)
        # A handful of patches: loop over them, vectorized over points.
        candidates = np.stack([self._closest_on(i, x) for i in range(len(self.o))], axis=-2)
        d = np.linalg.norm(candidates - x[..., None, :], axis=-1)
        return np.take_along_axis(candidates, np.argmin(d, axis=-1)[..., None, None], axis=-2)[..., 0, :]

    def normal_at(self, p):
        """Normal of the patch nearest to each point."""
        p = np.asarray(p, dtype=np.float64)
        d = np.stack([np.linalg.norm(p - self._closest_on(i, p), axis=-1) for i in range(len(self.o))], axis=-1)
        return self.n[np.argmin(d, axis=-1)]

    def _closest_on(self, i, x):
        basis = np.stack([self.e1[i], self.e2[i]], axis=-1)
        st = np.linalg.lstsq(basis, (x - self.o[i]).reshape(-1, 3).T, rcond=None)[0].T
        st = np.clip(st, 0.0, 1.0).reshape(*x.shape[:-1], 2)
        return self.o[i] + st[..., :1] * self.e1[i] + st[..., 1:] * self.e2[i]

    def sample(self, n, rng):
        which = rng.choice(len(self.o), size=n, p=self.area / self.area.sum())
        st = rng.uniform(0, 1, (n, 2))
        p = self.o[which] + st[:, :1] * self.e1[which] + st[:, 1:] * self.e2[which]
        return p, self.n[which].copy()

    def params(self):
        return {"patches": np.stack([self.o, self.e1, self.e2], axis=1).tolist()}


# ==================================================================== builders
def sphere(center=(0.0, 0.0, 0.0), radius: float = 1.0, n_nodes: int = 320, levels: int = 3,
           seed: int = 0) -> SlimModel:
    """A sphere: a root node holding the whole sphere, then `levels` levels of
    surface nodes (the finest has about n_nodes), each the exact sphere."""
    shape = Sphere(center, radius)
    root = (shape.c[None], np.array([1.25 * shape.radius]))
    return _assemble(shape, [root, *_surface_levels(shape, n_nodes, levels)], _exact_quadric, seed)


def ellipsoid(center=(0.0, 0.0, 0.0), axes=(1.0, 0.7, 0.5), n_nodes: int = 320, levels: int = 3,
              seed: int = 0) -> SlimModel:
    """An axis-aligned ellipsoid, exact in every node (like sphere())."""
    shape = Ellipsoid(center, axes)
    root = (shape.c[None], np.array([1.25 * shape.a.max()]))
    return _assemble(shape, [root, *_surface_levels(shape, n_nodes, levels)], _exact_quadric, seed)


def torus(center=(0.0, 0.0, 0.0), major: float = 1.0, minor: float = 0.4, n_nodes: int = 800,
          levels: int = 2, seed: int = 0) -> SlimModel:
    """A torus around z.  Roots: nodes on the tube's centre circle whose
    supports hold the whole tube cross-section; below them `levels` levels of
    surface nodes.  Every node is the weighted least-squares quadric of
    Torus.function over its support, so the model is approximate; `errors`
    holds each node's measured deviation (see docs/FORMAT.md)."""
    shape = Torus(center, major, minor)
    n_roots = max(6, math.ceil(2 * math.pi * shape.major / shape.minor))
    roots = (shape.core_lattice(n_roots), np.full(n_roots, 1.5 * shape.minor))
    return _assemble(shape, [roots, *_surface_levels(shape, n_nodes, levels)], _fitted_quadric, seed)


def plane_patches(patches=None, cells: int = 8, seed: int = 0) -> SlimModel:
    """Degree-1 nodes on planar rectangles (PlanePatches and its default set).  Each patch is a quadtree: one root node, then 2x2, 4x4 ...
    cells x cells leaf nodes (cells a power of two)."""
    shape = PlanePatches() if patches is None else PlanePatches(patches)
    cells = int(cells)
    if cells < 1 or cells & (cells - 1):
        raise SlimInputError(f"cells must be a power of two >= 1, got {cells}")
    level_nodes, parents, offset, prev = [], [], 0, None
    m = 1
    while m <= cells:
        i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        i, j = i.ravel(), j.ravel()
        st = np.stack([(i + 0.5) / m, (j + 0.5) / m], axis=-1)
        n_patch = len(shape.o)
        pid = np.repeat(np.arange(n_patch), m * m)
        st = np.tile(st, (n_patch, 1))
        centers = shape.o[pid] + st[:, :1] * shape.e1[pid] + st[:, 1:] * shape.e2[pid]
        # Cover the cell (half diagonal) with margin so neighbouring supports overlap.
        half_diag = 0.5 * np.linalg.norm(shape.e1[pid] + shape.e2[pid], axis=-1) / m
        radii = 1.5 * half_diag
        if prev is None:
            par = np.full(len(centers), -1)
        else:
            half = m // 2
            par = prev + pid * half * half + (np.tile(i, n_patch) // 2) * half + np.tile(j, n_patch) // 2
        level_nodes.append((centers, radii, shape.n[pid]))
        parents.append(par)
        prev, offset, m = offset, offset + len(centers), m * 2
    centers = np.concatenate([c for c, _, _ in level_nodes])
    radii = np.concatenate([r for _, r, _ in level_nodes])
    normals = np.concatenate([n for _, _, n in level_nodes])
    coeffs = np.zeros((len(centers), N_MONOMIALS))
    coeffs[:, 1:4] = normals  # g(u) = n . u: the plane through the centre, exact
    model = SlimModel(centers, radii, np.ones(len(centers), np.int8), coeffs, np.concatenate(parents),
                      None, True, _metadata(shape, {"cells": cells}))
    model.errors = node_errors(model, shape, seed=seed)
    return model.validate()


# ============================================================ scans
def sample_scan(shape: Shape, n_points: int, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points (n,3), unit normals (n,3)) uniform by area on the shape, points
    displaced by isotropic Gaussian noise of std `noise`; deterministic in seed."""
    n_points = int(n_points)
    if n_points < 1:
        raise SlimInputError(f"n_points must be >= 1, got {n_points}")
    if not (math.isfinite(noise) and noise >= 0):
        raise SlimInputError(f"noise must be finite and >= 0, got {noise!r}")
    rng = np.random.default_rng(seed)
    points, normals = shape.sample(n_points, rng)
    if noise > 0:
        points = points + rng.normal(0.0, noise, points.shape)
    return points, normals


# ============================================================ error measurement
def node_errors(model: SlimModel, shape: Shape, samples: int = 24, rounds: int = 3,
                seed: int = 0) -> np.ndarray:
    """Measured max deviation (model units) between each node's zero set and
    the true surface inside its support, both ways: (a) true surface points
    in the support, Newton-projected onto the node's zero set; (b) zero-set
    points in the support, measured against the true surface.  A true
    surface point whose projection fails counts 2 r (the support diameter).

    The max is searched, not just sampled: `samples` random start points per
    node, then `rounds` of local refinement around each node's worst point
    (the deviation peaks at the support boundary, where uniform samples are
    sparse).  Vectorized over nodes x samples."""
    rng = np.random.default_rng(seed)
    c, r = model.centers[:, None, :], model.radii[:, None]
    node = np.arange(model.node_count)[:, None]  # the owner of every (node, sample) row

    def surface_to_zero_set(u):
        surf = shape.closest_point(c + r[..., None] * u)
        u_surf = (surf - c) / r[..., None]
        u_proj, ok = _project_to_zero_set(model.coeffs, u_surf, node)
        dist = np.where(ok, np.linalg.norm(u_proj - u_surf, axis=-1), 2.0) * r
        return np.where(np.sum(u_surf ** 2, axis=-1) < 1.0, dist, 0.0)

    def zero_set_to_surface(u):
        u_zero, ok = _project_to_zero_set(model.coeffs, u, node)
        ok &= np.sum(u_zero ** 2, axis=-1) <= 1.0
        x = c + r[..., None] * u_zero
        return np.where(ok, shape.distance(np.where(ok[..., None], x, c)), 0.0)

    ring = _boundary_ring(model, shape)
    return np.maximum.reduce([
        _search_max(surface_to_zero_set, model.node_count, samples, rounds, rng),
        _search_max(zero_set_to_surface, model.node_count, samples, rounds, rng),
        surface_to_zero_set(ring).max(axis=1),
        zero_set_to_surface(ring).max(axis=1),
    ])


def _boundary_ring(model: SlimModel, shape: Shape, angles: int = 32, iterations: int = 16) -> np.ndarray:
    """(N, 2 * angles, 3) local points of the true surface where it leaves each
    support (found by bisection along `angles` tangent directions from the
    surface point nearest the centre), and at 0.8 of the way there: the
    deviation of a local fit peaks on that boundary curve."""
    c, r = model.centers, model.radii
    p0 = shape.closest_point(c)
    n0 = shape.normal_at(p0)
    helper = np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = _unit(np.cross(n0, helper))
    t2 = np.cross(n0, t1)
    alpha = 2 * math.pi * np.arange(angles) / angles
    tangent = np.cos(alpha)[None, :, None] * t1[:, None] + np.sin(alpha)[None, :, None] * t2[:, None]

    def local(rho):
        q = shape.closest_point(p0[:, None] + (r[:, None] * rho)[..., None] * tangent)
        return (q - c[:, None]) / r[:, None, None]

    lo = np.zeros((len(c), angles))
    hi = np.full((len(c), angles), 1.5)
    for _ in range(iterations):  # |u| grows along the direction while the patch is a graph
        mid = 0.5 * (lo + hi)
        out = np.sum(local(mid) ** 2, axis=-1) >= 1.0
        lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
    return np.concatenate([local(lo), local(0.8 * lo)], axis=1)


def _search_max(fun, n, samples, rounds, rng):
    """Per-node max of fun(u (n, S, 3)) -> (n, S) over the unit ball: random
    starts, then rounds of perturbations (shrinking steps) around the best."""
    u = np.broadcast_to(_unit_ball(rng, samples)[None], (n, samples, 3))
    val = fun(u)
    best = np.argmax(val, axis=1)
    best_u = u[np.arange(n), best]
    best_v = val[np.arange(n), best]
    step = 0.25
    for _ in range(rounds):
        trial = best_u[:, None] + step * _unit_ball(rng, samples)[None]
        norm = np.linalg.norm(trial, axis=-1, keepdims=True)
        trial = np.where(norm > 1, trial / np.maximum(norm, 1e-300), trial)  # stay in the ball
        tv = fun(trial)
        i = np.argmax(tv, axis=1)
        better = tv[np.arange(n), i] > best_v
        best_u = np.where(better[:, None], trial[np.arange(n), i], best_u)
        best_v = np.where(better, tv[np.arange(n), i], best_v)
        step *= 0.5
    return best_v


def _project_to_zero_set(coeffs, u, owner=None):
    """Rows of u (..., 3) projected onto their node polynomial's zero set
    (coeffs (N, 20), owner (...) the node of each row; default row i is node
    i); returns the end points (..., 3) and whether each converged."""
    u = np.asarray(u, dtype=np.float64)
    if owner is not None:
        owner = np.broadcast_to(owner, u.shape[:-1]).reshape(-1)
    x, ok = project_local(coeffs, u.reshape(-1, 3), owner=owner, tolerance=TRUTH_TOLERANCE,
                          steps=TRUTH_STEPS, min_gradient=TRUTH_MIN_GRADIENT, polish=True)
    return x.reshape(u.shape), ok.reshape(u.shape[:-1])


# ============================================================ assembly
def _surface_levels(shape, n_leaves: int, levels: int):
    n_leaves, levels = int(n_leaves), int(levels)
    if n_leaves < 12:
        raise SlimInputError(f"n_nodes must be >= 12, got {n_leaves}")
    if not 1 <= levels <= 8:
        raise SlimInputError(f"levels must be 1..8, got {levels}")
    out = []
    for depth in reversed(range(levels)):  # coarse to fine
        count = max(12, round(n_leaves / 4 ** depth))
        centers = shape.lattice(count)
        radii = SUPPORT_FACTOR * kth_neighbour_distance(centers, NEIGHBOUR_RANK)
        out.append((centers, radii))
    return out


def _assemble(shape, levels, local_fit, seed) -> SlimModel:
    """Stack levels (coarse first); parent = nearest node centre one level up."""
    centers = np.concatenate([c for c, _ in levels])
    radii = np.concatenate([r for _, r in levels])
    parents, start = [np.full(len(levels[0][0]), -1)], 0
    for (above, _), (here, _) in zip(levels, levels[1:]):
        parents.append(start + nearest_index(here, above))
        start += len(above)
    parents = np.concatenate(parents)
    # A child's support is never larger than its parent's (few coarse nodes
    # would otherwise get supports wider than the shape).  Levels are stored
    # coarse first, so one pass in order caps whole chains.
    for lo, hi in _level_ranges(levels)[1:]:
        radii[lo:hi] = np.minimum(radii[lo:hi], radii[parents[lo:hi]])
    coeffs = local_fit(shape, centers, radii)
    model = SlimModel(centers, radii, np.full(len(centers), 2, np.int8), coeffs,
                      parents, None, True,
                      _metadata(shape, {"levels": [len(c) for c, _ in levels]}))
    model.errors = node_errors(model, shape, seed=seed)
    return model.validate()


def _level_ranges(levels):
    ends = np.cumsum([len(c) for c, _ in levels])
    return list(zip(np.concatenate([[0], ends[:-1]]), ends))


def _exact_quadric(shape, centers, radii):
    """The global quadric x.A.x + b.x + k re-expressed exactly in each node's
    frame x = c + r u, divided by its gradient norm at the node centre (or by
    its largest coefficient where that gradient vanishes) so it is O(1)."""
    A, b, k = shape.quadric()
    r = radii[:, None]
    lin = r * (2 * centers @ A + b)  # d/du at u = 0
    const = np.einsum("ni,ij,nj->n", centers, A, centers) + centers @ b + k
    coeffs = np.zeros((len(centers), N_MONOMIALS))
    coeffs[:, 0] = const
    coeffs[:, 1:4] = lin
    r2 = radii ** 2
    coeffs[:, 4], coeffs[:, 5], coeffs[:, 6] = r2 * A[0, 0], r2 * A[1, 1], r2 * A[2, 2]
    coeffs[:, 7], coeffs[:, 8], coeffs[:, 9] = 2 * r2 * A[0, 1], 2 * r2 * A[1, 2], 2 * r2 * A[2, 0]
    scale = np.linalg.norm(lin, axis=-1)
    scale = np.where(scale > 1e-12 * np.abs(coeffs).max(axis=-1), scale, np.abs(coeffs).max(axis=-1))
    return coeffs / scale[:, None]


def _fitted_quadric(shape, centers, radii, samples: int = 400):
    """Weighted least squares of shape.function / r over the unit ball, weights
    favouring the zero set (1 / (1 + (f / 0.2)^2)); batched 10x10 normal
    equations, one per node."""
    rng = np.random.default_rng(12345)
    u = _unit_ball(rng, samples)  # the same local samples in every node
    basis = monomial_basis(u)[:, :10]  # (S, 10)
    target = shape.function(centers[:, None, :] + radii[:, None, None] * u[None]) / radii[:, None]
    w = 1.0 / (1.0 + (target / 0.2) ** 2)
    lhs = np.einsum("ns,sa,sb->nab", w, basis, basis)
    rhs = np.einsum("ns,sa,ns->na", w, basis, target)
    lhs += 1e-12 * np.trace(lhs, axis1=1, axis2=2)[:, None, None] * np.eye(10)
    coeffs = np.zeros((len(centers), N_MONOMIALS))
    coeffs[:, :10] = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return coeffs


def _metadata(shape, extra) -> dict:
    return {"units": "m", "source": {"generator": "slim_addon.core.shapes", "shape": shape.name,
                                     "params": shape.params(), **extra}}


# ============================================================ geometry helpers
def fibonacci_sphere(n: int) -> np.ndarray:
    """n quasi-uniform unit vectors (golden-angle spiral), deterministic."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    rho = np.sqrt(np.clip(1 - z * z, 0, None))
    phi = GOLDEN_ANGLE * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def kth_neighbour_distance(points: np.ndarray, k: int) -> np.ndarray:
    """Distance from each point to its k-th nearest other point (brute force
    in row blocks: fine for the few thousand nodes of a sample model)."""
    points = np.asarray(points, dtype=np.float64)
    k = min(k, len(points) - 1)
    out = np.empty(len(points))
    for start in range(0, len(points), CHUNK):
        block = points[start:start + CHUNK]
        d2 = np.sum((block[:, None, :] - points[None]) ** 2, axis=-1)
        out[start:start + CHUNK] = np.sqrt(np.partition(d2, k, axis=1)[:, k])  # column 0 is the point itself
    return out


def nearest_index(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Index of the nearest point for each query (brute force in row blocks)."""
    out = np.empty(len(queries), dtype=np.int64)
    for start in range(0, len(queries), CHUNK):
        block = queries[start:start + CHUNK]
        out[start:start + CHUNK] = np.argmin(np.sum((block[:, None, :] - points[None]) ** 2, axis=-1), axis=1)
    return out


def _unit_ball(rng, n):
    d = _unit(rng.standard_normal((n, 3)))
    return d * rng.uniform(0, 1, (n, 1)) ** (1 / 3)


def _unit(v, fallback=None):
    v = np.asarray(v, dtype=np.float64)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if fallback is None:
        return v / np.where(norm > 0, norm, 1.0)
    return np.where(norm > 0, v / np.where(norm > 0, norm, 1.0), fallback)


def _rejection(draw, bound, n, rng):
    """n accepted draws, where draw(m) -> (values, density <= bound)."""
    chunks, have = [], 0
    while have < n:
        values, density = draw(max(2 * (n - have), 64))
        keep = rng.uniform(0, bound, len(density)) < density
        chunks.append(values[keep])
        have += int(keep.sum())
    return np.concatenate(chunks)[:n]


def _vec3(v, what):
    arr = np.asarray(v, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SlimInputError(f"{what} must be three finite numbers, got {v!r}")
    return arr


def _positive(v, what):
    val = float(v)
    if not (math.isfinite(val) and val > 0):
        raise SlimInputError(f"{what} must be finite and > 0, got {v!r}")
    return val
