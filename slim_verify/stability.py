"""Numerical stability on stiff and extreme cases: the cases, their
measured bounds and the code that measures them (issue 8).

    cases(stages=None) -> list[StabilityCase]     every case, or those of some stages
    run_case(case, env) -> CaseResult             measure one case, judge it by its bound
    run_cases(stages, env) -> list[CaseResult]
    format_table(results, markdown=False) -> str  the table of docs/STABILITY.md

Stages:

- "cpu": the float64 reference ray caster (raycast.py) against analytic
  truth (ray-quadric and ray-plane roots in extended precision), or
  against itself where the model is not analytic (translation invariance).
- "gpu": the GPU passes against the reference on the same scenes; needs a
  `gpu_render(model, camera, options) -> buffers` in `Env` (the core never
  imports bpy; cli/cmd_stability.py and the tests provide one).
- "fit": fit.py on hostile scans, the rendered result against the true
  surface.
- "polygonize": polygonize.py on thin sheets, near-touching parts and
  singular points on lattice corners, vertices against the true surface.

Render cases measure, over the covered pixels (the union of both masks, so
a pixel only one side covers counts as a failure): the depth error as a
fraction of a length scale (the model's bounding diagonal unless the case
says otherwise) and the normal error in degrees, and count NaN/Inf where
the buffer contract (docs/RENDERING.md) allows none.  A bound asks for the
depth error to stay within `depth` on at least `depth_fraction` of the
covered pixels (the same for normals) and may add named checks on other
measured quantities.  The GPU bounds are the renderer's targets: depth
<= 1e-4 of the diagonal on >= 99.5 % of the covered pixels, normals
<= 1 degree on >= 99 %.  Reference bounds were measured (docs/STABILITY.md
has the numbers) and are set with a margin over them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimError
from slim_addon.core.mesh.field import SupportIndex
from slim_addon.core.render.intersect import solve_ray_roots
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_MONOMIALS
from slim_addon.core.render.options import KAPPA, RenderOptions
from slim_addon.core.render import raycast
from . import shapes

STAGES = ("cpu", "gpu", "fit", "polygonize")
LONG = np.longdouble  # 80-bit on x86-64: truth has ~3 more digits than float64

# The GPU renderer's targets (issue 4), also the floor every render case meets.
GPU_DEPTH = 1e-4
GPU_DEPTH_FRACTION = 0.995
GPU_NORMAL_DEG = 1.0
GPU_NORMAL_FRACTION = 0.99

IMAGE = 64  # pixels a side for render cases (odd sizes where a ray must be exact)


# ====================================================================== data
@dataclass(frozen=True)
class Check:
    """A named measured quantity that must satisfy `op` against `limit`."""

    name: str
    op: str  # "<=", ">=", "=="
    limit: float

    def holds(self, value) -> bool:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        if self.op == "<=":
            return value <= self.limit
        if self.op == ">=":
            return value >= self.limit
        return value == self.limit

    def text(self) -> str:
        return f"{self.name} {self.op} {_fmt(self.limit)}"


@dataclass(frozen=True)
class Bound:
    depth: float | None = None  # depth error / length scale ...
    depth_fraction: float = 1.0  # ... on at least this fraction of covered pixels
    normal_deg: float | None = None
    normal_fraction: float = 1.0
    distance: float | None = None  # worst distance error / length scale (solver, fit, mesh)
    min_covered: int = 1  # fewer covered pixels/samples would test nothing
    max_covered: int | None = None  # 0 where everything must miss
    nan: int = 0  # NaN/Inf allowed (always 0)
    checks: tuple[Check, ...] = ()
    diagonal: bool = False  # errors relative to the model's diagonal even where the scene has its own scale
    float32: bool = False  # depth is a float32 buffer: one float32 ulp of the depth is allowed on top
    error: str = ""  # the case must raise a SlimError whose message contains this
    accept_error: str = ""  # a SlimError whose type or message contains this also passes
    info: tuple[str, ...] = ()  # measured quantities shown in the table without a bound

    def text(self) -> str:
        parts = []
        if self.depth is not None:
            parts.append(f"depth <= {_fmt(self.depth)}" + _frac(self.depth_fraction))
        if self.normal_deg is not None:
            parts.append(f"normal <= {_fmt(self.normal_deg)} deg" + _frac(self.normal_fraction))
        if self.distance is not None:
            parts.append(f"distance <= {_fmt(self.distance)}")
        if self.max_covered is not None:
            parts.append(f"covered <= {self.max_covered}")
        parts += [c.text() for c in self.checks]
        if self.error:
            parts.append(f"raises '{self.error}'")
        return "; ".join(parts) or "no NaN"


GPU_BOUND = Bound(depth=GPU_DEPTH, depth_fraction=GPU_DEPTH_FRACTION, normal_deg=GPU_NORMAL_DEG,
                  normal_fraction=GPU_NORMAL_FRACTION, diagonal=True, float32=True)


@dataclass
class Measurement:
    covered: int = 0  # pixels (render) or samples (solver, fit, mesh) measured
    depth_worst: float = math.nan  # / length scale
    depth_ok: float = math.nan  # fraction of covered within the bound's depth
    normal_worst: float = math.nan  # degrees
    normal_ok: float = math.nan
    distance_worst: float = math.nan  # / length scale
    nan_count: int = 0
    extra: dict = field(default_factory=dict)  # named quantities for Bound.checks


@dataclass
class Env:
    """What a run needs from outside the core."""

    gpu_render: Callable | None = None  # (model, camera, options) -> buffers
    gpu_device: str = ""
    cache: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StabilityCase:
    name: str
    stage: str
    description: str
    bound: Bound
    measure: Callable[[Env, Bound], Measurement] = field(compare=False, repr=False)


@dataclass
class CaseResult:
    case: StabilityCase
    measurement: Measurement | None
    failures: list[str]
    seconds: float
    skipped: str = ""  # why the case did not run
    raised: str = ""  # the clean error a case expected

    @property
    def passed(self) -> bool:
        return not self.skipped and not self.failures


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    x = float(x)
    if x == 0:
        return "0"
    if math.isinf(x):
        return "inf"
    if 1e-3 <= abs(x) < 1e4:
        return f"{x:.4g}"
    return f"{x:.2e}"


def _frac(f: float) -> str:
    return "" if f >= 1.0 else f" on {100 * f:g}%"


# ==================================================================== truth
class QuadricSurface:
    """F(x) = y.A.y + b.y + k, y = x - origin, negative inside; roots along
    rays in extended precision with the stable quadratic."""

    def __init__(self, A, b, k, origin=(0.0, 0.0, 0.0)):
        self.A = np.asarray(A, dtype=np.float64)
        self.b = np.asarray(b, dtype=np.float64)
        self.k = float(k)
        self.origin = np.asarray(origin, dtype=np.float64)

    def roots(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t (R, 2), slope dF/dt (R, 2)) in LONG, NaN where absent."""
        y = o.astype(LONG) - self.origin.astype(LONG)
        dd = d.astype(LONG)
        A, b = self.A.astype(LONG), self.b.astype(LONG)
        a2 = np.einsum("ri,ij,rj->r", dd, A, dd)
        a1 = 2 * np.einsum("ri,ij,rj->r", y, A, dd) + dd @ b
        a0 = np.einsum("ri,ij,rj->r", y, A, y) + y @ b + LONG(self.k)
        t = np.full((len(o), 2), np.nan, dtype=LONG)
        quad = a2 != 0
        lin = ~quad & (a1 != 0)
        disc = a1 * a1 - 4 * a2 * a0
        real = quad & (disc >= 0)
        sq = np.sqrt(np.where(real, disc, 0))
        qq = -(a1 + np.where(a1 >= 0, sq, -sq)) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t[real, 0] = (qq / np.where(a2 != 0, a2, 1))[real]
            second = real & (qq != 0)
            t[second, 1] = (a0 / np.where(qq != 0, qq, 1))[second]
            t[lin, 0] = (-a0 / np.where(a1 != 0, a1, 1))[lin]
        t.sort(axis=1)
        slope = 2 * a2[:, None] * t + a1[:, None]
        return t, slope

    def normals(self, x: np.ndarray) -> np.ndarray:
        y = x.astype(LONG) - self.origin.astype(LONG)
        g = 2 * y @ self.A.astype(LONG) + self.b.astype(LONG)
        return (g / np.linalg.norm(g.astype(np.float64), axis=1)[:, None]).astype(np.float64)

    def distance(self, x: np.ndarray) -> np.ndarray:
        """First-order distance |F| / |grad F| (exact for planes)."""
        y = x.astype(LONG) - self.origin.astype(LONG)
        f = np.einsum("ri,ij,rj->r", y, self.A.astype(LONG), y) + y @ self.b.astype(LONG) + LONG(self.k)
        g = 2 * y @ self.A.astype(LONG) + self.b.astype(LONG)
        return (np.abs(f) / np.sqrt(np.sum(g * g, axis=1))).astype(np.float64)

    @classmethod
    def sphere(cls, center, radius: float) -> "QuadricSurface":
        return cls(np.eye(3), np.zeros(3), -float(radius) ** 2, center)

    @classmethod
    def ellipsoid(cls, center, axes) -> "QuadricSurface":
        return cls(np.diag(1.0 / np.asarray(axes, dtype=np.float64) ** 2), np.zeros(3), -1.0, center)

    @classmethod
    def plane(cls, normal, point=(0.0, 0.0, 0.0)) -> "QuadricSurface":
        n = np.asarray(normal, dtype=np.float64)
        return cls(np.zeros((3, 3)), n / np.linalg.norm(n), 0.0, point)


class SheetsSurface:
    """F(x) = sign * prod_i (x[axis] - a_i): parallel planes (a cubic for
    three sheets)."""

    def __init__(self, axis: int, positions, sign: float = 1.0):
        self.axis, self.a, self.sign = int(axis), np.asarray(positions, dtype=np.float64), float(sign)

    def _slope(self, x: np.ndarray) -> np.ndarray:
        v = x[..., None] - self.a  # (..., n)
        total = np.zeros(x.shape, dtype=v.dtype)
        for j in range(len(self.a)):
            total += np.prod(np.delete(v, j, axis=-1), axis=-1)
        return self.sign * total

    def roots(self, o, d):
        oe, de = o[:, self.axis].astype(LONG), d[:, self.axis].astype(LONG)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.a.astype(LONG)[None, :] - oe[:, None]) / np.where(de != 0, de, np.nan)[:, None]
        t.sort(axis=1)
        slope = self._slope(oe[:, None] + t * de[:, None]) * de[:, None]
        return t, slope

    def normals(self, x):
        n = np.zeros((len(x), 3))
        n[:, self.axis] = np.sign(self._slope(x[:, self.axis]))
        return n


def truth_buffers(surface, model: SlimModel, camera: Camera, options: RenderOptions | None = None,
                  node_ids=None) -> dict:
    """What the renderer must show for a model that is exactly `surface`
    inside its supports: per pixel the nearest root with depth in
    [near, far], entering the solid when culling, inside a drawn support
    (w > 0).  float64 mask, depth, position, normal (misses as the buffer
    contract has them)."""
    with np.errstate(invalid="ignore"):  # NaN roots (none) flow through to misses
        return _truth_buffers(surface, model, camera, options or RenderOptions(), node_ids)


def _truth_buffers(surface, model, camera, options, node_ids) -> dict:
    cull = options.culling_for(model.oriented)
    o, d = camera.pixel_rays()
    h, w = o.shape[:2]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    _, _, fwd = camera.basis()
    depth0 = (o - np.array(camera.eye)) @ fwd
    dfwd = d @ fwd
    t, slope = surface.roots(o, d)
    depth = depth0[:, None].astype(LONG) + t * dfwd[:, None]
    ok = (depth >= camera.near) & (depth <= camera.far)
    if cull:
        ok &= slope <= 0
    ids = raycast.drawn_node_ids(model, node_ids)
    index = SupportIndex(model.centers[ids], model.radii[ids])
    for j in range(t.shape[1]):
        rows = np.flatnonzero(ok[:, j])
        pts = (o[rows].astype(LONG) + t[rows, j, None] * d[rows].astype(LONG)).astype(np.float64)
        inside = np.zeros(len(rows), dtype=bool)
        pi, _ = index.pairs(pts)
        inside[pi] = True
        ok[rows[~inside], j] = False
    t_hit = np.where(ok, t, np.inf).min(axis=1)
    hit = np.isfinite(t_hit)
    # Without culling a node may blend its other root when it lies within
    # KAPPA r of p-hat (RENDERING.md, pass 2): near silhouettes the picture
    # is then not the analytic surface by definition; such pixels are left out.
    others = np.where(ok & (t != t_hit[:, None]), t, np.inf)
    reach = KAPPA * float(model.radii[ids].max()) if len(ids) else 0.0
    ambiguous = hit & (np.abs(others - t_hit[:, None]).min(axis=1) <= reach)
    t64 = np.where(hit, t_hit, 0).astype(np.float64)
    pos = np.where(hit[:, None], (o.astype(LONG) + t_hit[:, None] * d.astype(LONG)), 0).astype(np.float64)
    normal = np.zeros_like(pos)
    if hit.any():
        normal[hit] = surface.normals(pos[hit])
    out_depth = np.where(hit, (depth0 + t64 * dfwd), np.inf)
    return {"mask": hit.reshape(h, w), "depth": out_depth.reshape(h, w),
            "position": pos.reshape(h, w, 3), "normal": normal.reshape(h, w, 3),
            "ambiguous": ambiguous.reshape(h, w)}


# ================================================================= metrics
def buffer_garbage(buffers: dict) -> int:
    """NaN/Inf where the buffer contract allows none, plus depth that is
    not finite on hits or not +inf on misses."""
    bad = 0
    for key in ("position", "normal", "color", "weight"):
        if key in buffers:
            bad += int(np.count_nonzero(~np.isfinite(buffers[key])))
    mask, depth = buffers["mask"], buffers["depth"]
    bad += int(np.count_nonzero(~np.isfinite(depth[mask])))
    bad += int(np.count_nonzero(~np.isposinf(depth[~mask])))
    return bad


def compare_buffers(got: dict, expected: dict, scale: float, bound: Bound) -> Measurement:
    """Depth and normal errors of `got` against `expected` over the union
    of their masks (a pixel only one covers fails both tests)."""
    g_mask, e_mask = got["mask"], expected["mask"]
    skip = expected.get("ambiguous", np.zeros_like(e_mask))
    union = (g_mask | e_mask) & ~skip
    both = g_mask & e_mask & ~skip
    covered = int(union.sum())
    expected_depth = expected["depth"][both].astype(np.float64)
    depth_err = np.abs(got["depth"][both].astype(np.float64) - expected_depth) / scale
    if bound.float32:  # the stored value alone may be off by half an ulp; allow one
        depth_err = np.maximum(depth_err - np.spacing(np.abs(expected_depth).astype(np.float32)) / scale, 0.0)
    angle = angle_deg(got["normal"][both], expected["normal"][both])
    m = Measurement(covered=covered, nan_count=buffer_garbage(got))
    m.extra["mask_mismatch"] = int(covered - both.sum())
    m.extra["extra_hits"] = int(np.count_nonzero(g_mask & ~e_mask & ~skip))  # covered only by `got`
    m.extra["left_out"] = int(skip.sum())
    m.extra["iou"] = float(both.sum() / covered) if covered else 1.0
    if both.any():
        m.depth_worst = float(np.nanmax(depth_err))
        m.normal_worst = float(np.nanmax(angle))
    if covered:
        if bound.depth is not None:
            m.depth_ok = float(np.count_nonzero(depth_err <= bound.depth) / covered)
        if bound.normal_deg is not None:
            m.normal_ok = float(np.count_nonzero(angle <= bound.normal_deg) / covered)
    return m


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows in degrees, atan2(|a x b|, a.b): accurate down to
    1e-14 (arccos of the dot product bottoms out at ~1e-6 degrees)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.einsum("...i,...i->...", a, b)))


def judge(m: Measurement, bound: Bound) -> list[str]:
    """The parts of `bound` that `m` misses (empty: it passes)."""
    out = []
    if m.nan_count > bound.nan:
        out.append(f"{m.nan_count} NaN/Inf values")
    if m.covered < bound.min_covered:
        out.append(f"covers {m.covered} < {bound.min_covered}: the case tests nothing")
    if bound.max_covered is not None and m.covered > bound.max_covered:
        out.append(f"covers {m.covered} > {bound.max_covered}")
    if m.covered:
        # Per-pixel fractions for render cases; the worst value for sweeps.
        if bound.depth is not None:
            if not math.isnan(m.depth_ok):
                if not m.depth_ok >= bound.depth_fraction:
                    out.append(f"depth within {_fmt(bound.depth)} on {_fmt(m.depth_ok)} < {bound.depth_fraction}")
            elif not m.depth_worst <= bound.depth:
                out.append(f"depth {_fmt(m.depth_worst)} > {_fmt(bound.depth)}")
        if bound.normal_deg is not None:
            if not math.isnan(m.normal_ok):
                if not m.normal_ok >= bound.normal_fraction:
                    out.append(f"normal within {_fmt(bound.normal_deg)} deg on {_fmt(m.normal_ok)} "
                               f"< {bound.normal_fraction}")
            elif not m.normal_worst <= bound.normal_deg:
                out.append(f"normal {_fmt(m.normal_worst)} deg > {_fmt(bound.normal_deg)}")
        if bound.distance is not None and not m.distance_worst <= bound.distance:
            out.append(f"distance {_fmt(m.distance_worst)} > {_fmt(bound.distance)}")
    for check in bound.checks:
        value = _value(m, check.name)
        if not check.holds(value):
            out.append(f"{check.name} = {_fmt(value)}, need {check.op} {_fmt(check.limit)}")
    return out


# ================================================================== models
def quadric_nodes(surface: QuadricSurface, centers, radii, degree: int = 2) -> SlimModel:
    """Nodes at `centers` (model coordinates) each carrying the global
    quadric exactly, in its radius-scaled frame, divided by the gradient
    norm at its centre (so g is about a signed distance in local units).
    Centres are taken relative to the surface's origin, so a model far
    from the origin is exact when its origin is."""
    c = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(c),)).copy()
    y = c - surface.origin
    A, b, k = surface.A, surface.b, surface.k
    lin = r[:, None] * (2 * y @ A + b)
    coeffs = np.zeros((len(c), N_MONOMIALS))
    coeffs[:, 0] = np.einsum("ni,ij,nj->n", y, A, y) + y @ b + k
    coeffs[:, 1:4] = lin
    r2 = r * r
    coeffs[:, 4], coeffs[:, 5], coeffs[:, 6] = r2 * A[0, 0], r2 * A[1, 1], r2 * A[2, 2]
    coeffs[:, 7], coeffs[:, 8], coeffs[:, 9] = 2 * r2 * A[0, 1], 2 * r2 * A[1, 2], 2 * r2 * A[2, 0]
    scale = np.linalg.norm(lin, axis=1)
    scale = np.where(scale > 1e-12 * np.abs(coeffs).max(axis=1), scale, np.abs(coeffs).max(axis=1))
    coeffs /= scale[:, None]
    degrees = np.full(len(c), degree, dtype=np.int8)
    return SlimModel(c, r, degrees, coeffs).validate()


def grid_plane_model(cells: int = 8, degree: int = 1, normal=(0.0, 0.0, 1.0), half: float = 1.0) -> tuple:
    """(model, surface): a square [-half, half]^2 of the plane through the
    origin with `normal`, cells x cells nodes, each the exact plane stored
    at `degree` (higher terms exactly zero)."""
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    s = (np.arange(cells) + 0.5) / cells * 2 * half - half
    a, b = np.meshgrid(s, s)
    centers = a.reshape(-1, 1) * e1 + b.reshape(-1, 1) * e2
    radius = 1.5 * half / cells * math.sqrt(2)
    coeffs = np.zeros((len(centers), N_MONOMIALS))
    coeffs[:, 1:4] = n
    model = SlimModel(centers, np.full(len(centers), radius), np.full(len(centers), degree, np.int8),
                      coeffs).validate()
    return model, QuadricSurface.plane(n)


@lru_cache(maxsize=None)
def unit_sphere(n_nodes: int = 200) -> SlimModel:
    """The exact unit sphere's leaves (shapes.sphere), cached: treat as read-only."""
    m = shapes.sphere(n_nodes=n_nodes, levels=1)
    return m.subset(m.is_leaf)


def sphere_at(offset=(0.0, 0.0, 0.0), scale: float = 1.0, n_nodes: int = 200) -> tuple:
    """(model, surface): the unit sphere scaled and moved the way a file
    stores it (the local polynomials do not change)."""
    model = unit_sphere(n_nodes).transformed(scale, np.asarray(offset, dtype=np.float64))
    return model, QuadricSurface.sphere(offset, scale)


ELLIPSOID_AXES = (1.0, 0.6, 0.35)


@lru_cache(maxsize=None)
def _unit_ellipsoid() -> SlimModel:
    m = shapes.ellipsoid(axes=ELLIPSOID_AXES, n_nodes=240, levels=1)
    return m.subset(m.is_leaf)


def ellipsoid_at(offset=(0.0, 0.0, 0.0)) -> tuple:
    model = _unit_ellipsoid().transformed(1.0, np.asarray(offset, dtype=np.float64))
    return model, QuadricSurface.ellipsoid(offset, ELLIPSOID_AXES)


def sheets_model(positions=(-0.5, 0.1, 0.6), sign: float = 1.0) -> tuple:
    """(model, surface): one cubic node (centre 0, radius 1) whose zero set
    is the planes x = a_i: every ray along x meets three roots inside the
    support."""
    a = np.asarray(positions, dtype=np.float64)
    coeffs = np.zeros((1, N_MONOMIALS))
    # prod (x - a_i) = x^3 - s1 x^2 + s2 x - s3
    s1, s2, s3 = a.sum(), a[0] * a[1] + a[1] * a[2] + a[0] * a[2], a.prod()
    coeffs[0, 10], coeffs[0, 4], coeffs[0, 1], coeffs[0, 0] = sign, -sign * s1, sign * s2, -sign * s3
    model = SlimModel(np.zeros((1, 3)), [1.0], [3], coeffs).validate()
    return model, SheetsSurface(0, a, sign)


def framing(center, radius: float, size=IMAGE, projection="perspective", **kw) -> Camera:
    """Camera.framing of the surface's bounding sphere (not the supports')."""
    w, h = (size, size) if np.isscalar(size) else size
    return Camera.framing(np.asarray(center, dtype=np.float64), 1.05 * radius, w, h, projection=projection, **kw)


def _moved_camera(cam: Camera, offset) -> Camera:
    off = np.asarray(offset, dtype=np.float64)
    return Camera(cam.projection, tuple(np.array(cam.eye) + off), tuple(np.array(cam.target) + off), cam.up,
                  cam.fov_y_deg, cam.ortho_height, cam.near, cam.far, cam.width, cam.height)


# =================================================================== scenes
@dataclass
class Scene:
    """A model, a camera and what the picture must be (an analytic surface,
    or a reference scene the picture must equal, moved by `offset`)."""

    model: SlimModel
    camera: Camera
    surface: object = None
    options: RenderOptions = field(default_factory=RenderOptions)
    scale: float | None = None  # length scale of depth errors (default: the diagonal)
    reference: "Scene | None" = None  # translation invariance: same picture as this scene

    @property
    def length(self) -> float:
        return self.scale if self.scale is not None else self.model.diagonal()


SceneFn = Callable[[], Scene]


def _scene(env: Env, key: str, build: SceneFn) -> Scene:
    if key not in env.cache:
        env.cache[key] = build()
    return env.cache[key]


def _reference(env: Env, key: str, scene: Scene, dtype=np.float64) -> dict:
    ck = (key, "ref", np.dtype(dtype).name)
    if ck not in env.cache:
        env.cache[ck] = raycast.render(scene.model, scene.camera, scene.options, dtype=dtype)
    return env.cache[ck]


def cpu_render_case(name: str, description: str, bound: Bound, build: SceneFn) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        scene = _scene(env, name, build)
        got = _reference(env, name, scene)
        if scene.reference is not None:
            expected = raycast.render(scene.reference.model, scene.reference.camera, scene.reference.options,
                                      dtype=np.float64)
        else:
            expected = truth_buffers(scene.surface, scene.model, scene.camera, scene.options)
        m = compare_buffers(got, expected, scene.model.diagonal() if bound.diagonal else scene.length, bound)
        _, stats = raycast.render_with_stats(scene.model, scene.camera, scene.options, dtype=np.float64)
        hits = max(stats["hit_pixels"], 1)
        m.extra["blend_per_pixel"] = stats["blended_pairs"] / hits
        m.extra["weight_min"] = float(got["weight"][got["mask"]].min()) if got["mask"].any() else 0.0
        return m

    return StabilityCase(name, "cpu", description, bound, measure)


def gpu_render_case(name: str, description: str, bound: Bound, build: SceneFn) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        scene = _scene(env, name, build)
        got = env.gpu_render(scene.model, scene.camera, scene.options)
        ref = _reference(env, name, scene)
        return compare_buffers(got, ref, scene.model.diagonal() if bound.diagonal else scene.length, bound)

    return StabilityCase(name, "gpu", description, bound, measure)


# --------------------------------------------------------------- the scenes
def _plane_scene(degree: int) -> Scene:
    model, surface = grid_plane_model(degree=degree, normal=(0.3, -0.2, 1.0))
    cam = Camera(eye=(0.8, -1.1, 2.6), target=(0.0, 0.0, 0.0), fov_y_deg=45, near=0.1, far=20.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _nearly_planar_scene() -> Scene:
    # F = z + eps |x|^2: in every node the quadratic part is 1e-8 of the linear one.
    radius = 1.5 / 8 * math.sqrt(2)
    eps = 1e-8 / radius
    surface = QuadricSurface(eps * np.eye(3), np.array([0.0, 0.0, 1.0]), 0.0)
    plane, _ = grid_plane_model()
    model = quadric_nodes(surface, plane.centers, plane.radii)
    cam = Camera(eye=(0.8, -1.1, 2.6), target=(0.0, 0.0, 0.0), fov_y_deg=45, near=0.1, far=20.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _parallel_scene(height: float, projection: str = "perspective") -> Scene:
    # Odd image height: the middle row's rays have d.z == 0 exactly.
    model, surface = grid_plane_model(normal=(0.0, 0.0, 1.0))
    cam = Camera(projection, eye=(0.0, -3.0, height), target=(0.0, 0.0, height), up=(0.0, 0.0, 1.0),
                 fov_y_deg=50, ortho_height=2.0, near=0.1, far=20.0, width=IMAGE + 1, height=IMAGE + 1)
    return Scene(model, cam, surface)


def _sphere_scene(offset=(0.0, 0.0, 0.0), scale: float = 1.0, projection="perspective", **cam_kw) -> Scene:
    model, surface = sphere_at(offset, scale)
    return Scene(model, framing(offset, scale, projection=projection, **cam_kw), surface)


def _ellipsoid_scene(offset) -> Scene:
    model, surface = ellipsoid_at(offset)
    return Scene(model, framing(offset, max(ELLIPSOID_AXES), direction=(0.5, 0.3, 1.0)), surface)


@lru_cache(maxsize=None)
def _torus_model() -> SlimModel:
    m = shapes.torus(n_nodes=300, levels=1)
    return m.subset(m.is_leaf)


def _torus_moved_scene(offset) -> Scene:
    base = Scene(_torus_model(), framing((0, 0, 0), 1.4, direction=(0.3, 0.5, 1.0)))
    model = base.model.transformed(1.0, np.asarray(offset, dtype=np.float64))
    return Scene(model, _moved_camera(base.camera, offset), reference=base)


def _sheets_scene(from_positive: bool, cull: bool = True) -> Scene:
    model, surface = sheets_model()
    sign = 1.0 if from_positive else -1.0
    cam = Camera(eye=(3.0 * sign, 0.25, 0.15), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov_y_deg=40,
                 near=0.1, far=10.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _tiny_neighbours_model(ratio: float = 1e-6, count: int = 40) -> tuple:
    """The unit sphere's leaves plus a cluster of nodes `ratio` times their
    size around the point P, all exact."""
    big, surface = sphere_at()
    p = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    tiny_r = ratio * float(big.radii.mean())
    e1 = np.cross(p, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(p, e1)
    k = np.arange(count) + 0.5
    rad = 2.5 * tiny_r * np.sqrt(k / count)
    ang = shapes.GOLDEN_ANGLE * k
    pts = p + rad[:, None] * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    tiny = quadric_nodes(surface, pts, np.full(count, tiny_r))
    model = _concatenate(big, tiny)
    return model, surface, p, tiny_r


def _concatenate(*models: SlimModel) -> SlimModel:
    return SlimModel(np.concatenate([m.centers for m in models]), np.concatenate([m.radii for m in models]),
                     np.concatenate([m.degrees for m in models]), np.concatenate([m.coeffs for m in models]),
                     oriented=all(m.oriented for m in models)).validate()


def _tiny_zoom_scene() -> Scene:
    model, surface, p, tiny_r = _tiny_neighbours_model()
    # Zoomed so the tiny nodes are ~10 pixels across; errors in their radius.
    eye = p * (1 + 12 * tiny_r)
    cam = Camera(eye=tuple(eye), target=tuple(p), up=(0.0, 1.0, 0.0), fov_y_deg=30, near=tiny_r, far=1.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, scale=tiny_r)


def _tiny_whole_scene() -> Scene:
    model, surface, _, _ = _tiny_neighbours_model()
    return Scene(model, framing((0, 0, 0), 1.0), surface)


def _overlap_scene() -> Scene:
    # ~200 supports over every surface point: radius 0.75 on 1500 nodes.
    base = unit_sphere(1500)
    model = quadric_nodes(QuadricSurface.sphere((0, 0, 0), 1.0), base.centers, 0.75)
    return Scene(model, framing((0, 0, 0), 1.0, size=48), QuadricSurface.sphere((0, 0, 0), 1.0))


def _rim_plane_scene(eps: float) -> Scene:
    """One plane node whose plane z = (1 - eps) r cuts its support in a
    disc of radius ~ r sqrt(2 eps), where w <= (2 eps)^2."""
    r = 1.0
    coeffs = np.zeros((1, N_MONOMIALS))
    coeffs[0, 3], coeffs[0, 0] = 1.0, -(1.0 - eps)
    model = SlimModel(np.zeros((1, 3)), [r], [1], coeffs).validate()
    disc = r * math.sqrt(2 * eps) if eps > 0 else 0.01 * r
    cam = Camera("orthographic", eye=(0.3 * disc, 0.1 * disc, 3.0), target=(0.3 * disc, 0.1 * disc, 0.0),
                 ortho_height=3 * disc, near=0.1, far=10.0, width=IMAGE + 1, height=IMAGE + 1)
    return Scene(model, cam, QuadricSurface.plane((0, 0, 1), (0, 0, r * (1 - eps))), scale=r)


def _inside_supports_scene() -> Scene:
    model, surface = sphere_at()
    # Just outside the surface, inside the supports of the nodes around it.
    n = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    cam = Camera(eye=tuple(1.08 * n), target=tuple(0.2 * n + np.array([0.3, 0.1, 0.0])), up=(0.0, 1.0, 0.0),
                 fov_y_deg=80, near=1e-3, far=10.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _inside_solid_scene(cull: bool) -> Scene:
    model, surface = sphere_at()
    cam = Camera(eye=(0.1, 0.2, 0.3), target=(0.4, -0.1, 1.0), fov_y_deg=70, near=1e-3, far=10.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _near_cut_scene(projection: str, cull: bool) -> Scene:
    model, surface = sphere_at()
    cam = Camera(projection, eye=(0.2, 0.1, 1.6), target=(0.0, 0.0, 0.0), fov_y_deg=60, ortho_height=2.4,
                 near=0.75, far=4.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _clip_range_scene(projection: str, near: float, far: float, distance: float = 3.0, scale: float = 1.0) -> Scene:
    """The sphere of radius `scale` seen from `distance` radii (fov or
    orthographic height framing it) with the clip range [near, far]."""
    model, surface = sphere_at(scale=scale)
    d = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
    cam = Camera(projection, eye=tuple(distance * scale * d), target=(0.0, 0.0, 0.0), fov_y_deg=2 * math.degrees(
        math.atan(1.1 / distance)), ortho_height=2.3 * scale, near=near, far=far, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


# Measured reference errors are ~1e-15 of the diagonal and ~1e-13 degrees
# at the origin and grow with the distance from it (the centres' float64
# rounding): ~3e-10 / 4e-7 degrees at 1e7 (docs/STABILITY.md).
CPU_EXACT = Bound(depth=1e-9, depth_fraction=0.99, normal_deg=1e-6, normal_fraction=0.99)
CPU_FAR = Bound(depth=1e-8, depth_fraction=0.99, normal_deg=1e-5, normal_fraction=0.99)


def _render_scenes() -> list[tuple[str, str, SceneFn, Bound, Bound | None]]:
    out = []
    add = out.append
    for degree in (1, 2, 3):
        add((f"plane stored at degree {degree}",
             f"tilted plane of degree-{degree} nodes (terms past degree 1 exactly 0)",
             lambda degree=degree: _plane_scene(degree), CPU_EXACT, GPU_BOUND))
    add(("nearly planar quadric 1e-8", "quadratic part 1e-8 of the linear part in every node",
         _nearly_planar_scene, CPU_EXACT, GPU_BOUND))
    add(("rays parallel to a plane", "eye 0.05 above a plane, middle row exactly parallel (d.n = 0), grazing rows",
         lambda: _parallel_scene(0.05), CPU_EXACT, GPU_BOUND))
    add(("rays in a plane", "eye on the plane: every ray starts on it, the middle row lies in it",
         lambda: _parallel_scene(0.0), Bound(min_covered=0, max_covered=0), Bound(min_covered=0, max_covered=0)))
    add(("orthographic rays parallel to a plane", "all rays parallel to the plane, the middle row in it",
         lambda: _parallel_scene(0.0, "orthographic"), Bound(min_covered=0, max_covered=0),
         Bound(min_covered=0, max_covered=0)))
    add(("sphere silhouette (grazing rays)", "exact sphere, perspective, every silhouette pixel grazes",
         lambda: _sphere_scene(), CPU_EXACT, GPU_BOUND))
    for sign, label in ((True, "+x"), (False, "-x")):
        add((f"cubic with three roots, seen from {label}",
             "one cubic node x^3 part: planes x = -0.5, 0.1, 0.6 inside its support",
             lambda sign=sign: _sheets_scene(sign), CPU_EXACT, GPU_BOUND))
    add(("cubic with three roots, no culling", "the same from -x, back faces kept",
         lambda: _sheets_scene(False, cull=False), CPU_EXACT, GPU_BOUND))
    for scale in (1e-4, 1e4):
        add((f"sphere {2 * scale:g} across", f"exact sphere scaled by {scale:g}, camera framing it",
             lambda scale=scale: _sphere_scene(scale=scale), CPU_EXACT, GPU_BOUND))
    for dist in (1e3, 1e5, 1e7):
        off = (dist * 0.6, -dist * 0.48, dist * 0.64)
        far_bound = CPU_FAR if dist >= 1e7 else CPU_EXACT
        add((f"sphere {dist:g} from the origin", "in the file (centres moved, polynomials unchanged), camera near it",
             lambda off=off: _sphere_scene(off), far_bound, GPU_BOUND))
        add((f"ellipsoid {dist:g} from the origin", "exact ellipsoid moved in the file",
             lambda off=off: _ellipsoid_scene(off), far_bound, GPU_BOUND))
        add((f"torus {dist:g} from the origin", "fitted quadrics moved: same picture as at the origin",
             lambda off=off: _torus_moved_scene(off), far_bound, GPU_BOUND))
    add(("radius ratio 1e-6, zoomed", "40 nodes 1e-6 the size of their neighbours; errors in the small radius",
         _tiny_zoom_scene, CPU_EXACT, GPU_BOUND))
    add(("radius ratio 1e-6, whole model", "the same model framed whole",
         _tiny_whole_scene, CPU_EXACT, GPU_BOUND))
    add(("hundreds of overlapping supports", "1500 exact nodes of radius 0.75 on the unit sphere",
         _overlap_scene, Bound(depth=1e-9, depth_fraction=0.99, normal_deg=1e-6, normal_fraction=0.99,
                               checks=(Check("blend_per_pixel", ">=", 100),)), GPU_BOUND))
    # Where w is ~1e-30 whether a pixel is covered is rounding: hits must be
    # exact, and most of the disc covered; the GPU's float32 1 - rho^2 is 0
    # there (a miss), which is all it may do besides being exact.
    for eps in (1e-9, 1e-15):
        add((f"weights near 0 (rim plane, eps {eps:g})",
             "a plane cutting its support in a tiny disc: w <= (2 eps)^2 there, 0 on the rim",
             lambda eps=eps: _rim_plane_scene(eps),
             Bound(depth=1e-9, depth_fraction=0.95, normal_deg=1e-6, normal_fraction=0.95,
                   checks=(Check("depth_worst", "<=", 1e-12), Check("weight_min", "<=", 16 * eps ** 2))),
             Bound(min_covered=0, checks=(Check("extra_hits", "==", 0),))))
    add(("weight sum 0 (plane on the rim)", "the plane touches its support only on the rim: w = 0, a miss",
         lambda: _rim_plane_scene(0.0), Bound(min_covered=0, max_covered=0), Bound(min_covered=0, max_covered=0)))
    add(("camera inside support spheres", "eye 0.08 above an exact sphere, inside its nodes' supports",
         _inside_supports_scene, CPU_EXACT, GPU_BOUND))
    add(("camera inside the solid, culling", "every root exits the solid: all culled",
         lambda: _inside_solid_scene(True), Bound(min_covered=0, max_covered=0),
         Bound(min_covered=0, max_covered=0)))
    add(("camera inside the solid, no culling", "the inner side of the sphere",
         lambda: _inside_solid_scene(False), CPU_EXACT, GPU_BOUND))
    for projection in ("perspective", "orthographic"):
        for cull in (True, False):
            add((f"near plane cuts the surface, {projection}{'' if cull else ', no culling'}",
                 "the near plane crosses the sphere",
                 lambda projection=projection, cull=cull: _near_cut_scene(projection, cull), CPU_EXACT, GPU_BOUND))
    # far / near = 1e17 does not survive a float64 4x4 projection matrix
    # (orthographic near comes back as 0): the GPU, which only gets the
    # matrix, must refuse it cleanly; the reference takes the camera's.
    not_in_matrix = Bound(error="projection matrix gives near")
    for projection, near, far, gpu in (("orthographic", 1e-3, 1e14, not_in_matrix),
                                       ("orthographic", 1e-6, 1e9, GPU_BOUND),
                                       ("perspective", 1e-4, 1e13, GPU_BOUND),
                                       ("perspective", 1e-6, 1e9, GPU_BOUND)):
        add((f"{projection} clip range {near:g}..{far:g}", "huge far/near ratio, sphere 3 radii away",
             lambda p=projection, n=near, f=far: _clip_range_scene(p, n, f), CPU_EXACT, gpu))
    # Blender's orthographic viewport clips from -clip_end/2: the viewport
    # moves the eye ~500 back (viewport.positive_near).
    add(("orthographic eye 5000 radii away", "a 0.1-unit sphere, orthographic rays from 500 units, far 1e4",
         lambda: _clip_range_scene("orthographic", 1.0, 1e4, distance=5e3, scale=0.1), CPU_EXACT, GPU_BOUND))
    add(("perspective eye 5000 radii away", "a 0.1-unit sphere from 500 units with a 0.025 degree field",
         lambda: _clip_range_scene("perspective", 1.0, 1e4, distance=5e3, scale=0.1), CPU_EXACT, GPU_BOUND))
    add(("orthographic eye 1e4 away", "orthographic rays start 1e4 from a unit sphere, far 1e9",
         lambda: _clip_range_scene("orthographic", 1.0, 1e9, distance=1e4), CPU_EXACT, GPU_BOUND))
    return out


# ============================================================ solver sweeps
def _sphere_node(support: float = 1.25) -> SlimModel:
    """One node carrying the unit sphere |x|^2 = 1 exactly (support 1.25)."""
    return quadric_nodes(QuadricSurface.sphere((0, 0, 0), 1.0), np.zeros((1, 3)), support)


def _trace(model: SlimModel, o: np.ndarray, d: np.ndarray, cull: bool):
    n = len(o)
    return raycast.trace_pairs(model, o, d, 0.0, np.inf, np.arange(n), np.zeros(n, np.int64), cull)


def _nearest_truth(surface, o, d, cull: bool) -> np.ndarray:
    t, slope = surface.roots(o, d)
    with np.errstate(invalid="ignore"):
        ok = (t >= 0) & ((slope <= 0) if cull else True)
    return np.where(ok, t, np.inf).min(axis=1).astype(np.float64)


def measure_grazing(env: Env, bound: Bound) -> Measurement:
    """Rays passing the unit sphere at 1 - delta of its radius, delta from
    1e-2 down to 1e-14 (both roots within 1.4e-7 of the tangent point at
    the end), random directions: the entering root against extended
    precision, in units of the radius."""
    rng = np.random.default_rng(8)
    deltas = np.repeat(10.0 ** -np.arange(2, 15), 200)
    d = rng.normal(size=(len(deltas), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    side = np.cross(d, rng.normal(size=(len(deltas), 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    o = (1.0 - deltas)[:, None] * side - 3.0 * d
    model, surface = _sphere_node(), QuadricSurface.sphere((0, 0, 0), 1.0)
    hits = _trace(model, o, d, cull=True)
    truth = _nearest_truth(surface, o, d, cull=True)
    both = hits.hit & np.isfinite(truth)
    m = Measurement(covered=len(o), nan_count=_ray_garbage(hits))
    m.distance_worst = float(np.abs(hits.t[both] - truth[both]).max()) if both.any() else math.nan
    m.normal_worst = float(angle_deg(hits.normal[both], surface.normals(hits.position[both])).max())
    m.extra["found"] = float(np.mean(hits.hit == np.isfinite(truth)))
    return m


def measure_tangent(env: Env, bound: Bound) -> Measurement:
    """Rays exactly tangent to a sphere of radius 2 in a support of radius 4
    (g = |u|^2 - 1/4: every number dyadic): p has an exact double root,
    which must be found at the tangent point."""
    model = quadric_nodes(QuadricSurface.sphere((0, 0, 0), 2.0), np.zeros((1, 3)), 4.0)
    axes = np.eye(3)
    o, d, touch = [], [], []
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            for sign in (1.0, -1.0):
                for direction in (1.0, -1.0):
                    p = 2.0 * sign * axes[i]
                    o.append(p - 4.0 * direction * axes[j])
                    d.append(direction * axes[j])
                    touch.append(p)
    o, d, touch = np.array(o), np.array(d), np.array(touch)
    hits = _trace(model, o, d, cull=True)
    m = Measurement(covered=len(o), nan_count=_ray_garbage(hits))
    m.extra["found"] = float(hits.hit.mean())
    if hits.hit.any():
        m.distance_worst = float(np.abs(hits.position[hits.hit] - touch[hits.hit]).max() / 2.0)
        m.normal_worst = float(angle_deg(hits.normal[hits.hit], touch[hits.hit] / 2.0).max())
    return m


def measure_cubic_double_root(env: Env, bound: Bound) -> Measurement:
    """p(s) = k (s - a)^2 (s - b), a and b in [-0.8, 0.8] at least 1e-2
    apart: the simple root must always be found (error ~ eps / (a - b)^2);
    the double root is ill-posed (rounding may split it or lift it clear of
    zero), so it counts only when found: within ~sqrt(eps)."""
    rng = np.random.default_rng(9)
    n = 20000
    a, b = rng.uniform(-0.8, 0.8, n), rng.uniform(-0.8, 0.8, n)
    keep = np.abs(a - b) > 1e-2
    a, b = a[keep], b[keep]
    k = rng.uniform(0.3, 3.0, len(a)) * rng.choice([-1.0, 1.0], len(a))
    p = np.stack([-a * a * b, a * a + 2 * a * b, -(2 * a + b), np.ones(len(a))], axis=1) * k[:, None]
    roots = solve_ray_roots(p, np.ones(len(a)))
    simple = np.nanmin(np.abs(roots - b[:, None]), axis=1)
    double = np.nanmin(np.abs(roots - a[:, None]), axis=1)
    found = double < 1e-6
    m = Measurement(covered=len(a), nan_count=0)
    m.distance_worst = float(np.max(simple))
    m.extra["simple_found"] = float(np.mean(np.isfinite(simple) & (simple < 1e-6)))
    m.extra["double_error"] = float(double[found].max()) if found.any() else math.nan
    m.extra["double_found"] = float(found.mean())
    return m


def measure_cubic_clusters(env: Env, bound: Bound) -> Measurement:
    """Cubics with three roots a, a + delta, a + 2 delta inside [-1, 1],
    delta from 1e-1 to 1e-3: all three found; the error is bounded by the
    problem's conditioning eps / delta^2 (reported as worst error x delta^2)."""
    rng = np.random.default_rng(10)
    deltas = np.repeat([1e-1, 1e-2, 1e-3], 4000)
    a0 = rng.uniform(-0.7, 0.5, len(deltas))
    rts = np.stack([a0, a0 + deltas, a0 + 2 * deltas], axis=1)
    s1, s3 = rts.sum(axis=1), rts.prod(axis=1)
    s2 = rts[:, 0] * rts[:, 1] + rts[:, 1] * rts[:, 2] + rts[:, 0] * rts[:, 2]
    p = np.stack([-s3, s2, -s1, np.ones(len(deltas))], axis=1)
    roots = solve_ray_roots(p, np.ones(len(deltas)))
    three = np.all(np.isfinite(roots), axis=1)
    err = np.abs(roots - rts).max(axis=1)
    m = Measurement(covered=len(deltas), nan_count=0)
    m.distance_worst = float(np.max(np.where(three, err, np.inf)))
    m.extra["all_three_found"] = float(three.mean())
    m.extra["error_x_delta2"] = float(np.max(np.where(three, err * deltas ** 2, np.inf)))
    return m


def _ray_garbage(hits) -> int:
    bad = sum(int(np.count_nonzero(~np.isfinite(a))) for a in (hits.position, hits.normal, hits.weight))
    bad += int(np.count_nonzero(~np.isfinite(hits.t[hits.hit])))
    return bad


def measure_lod_clip_range(env: Env, bound: Bound) -> Measurement:
    """LOD cuts (core/lod.py, on and off) of a hierarchical sphere for
    perspective clip ranges up to far / near = 1e19 must equal the cut of
    an ordinary range: the far plane read from such a matrix degenerates."""
    from slim_addon.core.lod.cut import LodSettings, lod_cut

    model = shapes.sphere(n_nodes=200, levels=3)
    same, total = [], 0
    for enabled in (True, False):
        base = lod_cut(model, Camera(eye=(0.0, 0.0, 3.0), near=0.1, far=100.0, width=IMAGE, height=IMAGE),
                       LodSettings(enabled=enabled)).node_ids
        for near, far in ((1e-4, 1e12), (1e-4, 1e13), (1e-6, 1e13)):
            cam = Camera(eye=(0.0, 0.0, 3.0), near=near, far=far, width=IMAGE, height=IMAGE)
            ids = lod_cut(model, cam, LodSettings(enabled=enabled)).node_ids
            same.append(np.array_equal(np.sort(ids), np.sort(base)))
            total += len(ids)
    m = Measurement(covered=total)
    m.extra["same_cut"] = float(np.mean(same))
    return m


def _solver_cases() -> list[StabilityCase]:
    return [
        StabilityCase("grazing rays 1 - 1e-2 .. 1 - 1e-14 of the radius", "cpu",
                      "2600 rays near tangency to one exact sphere node, entering root vs extended precision",
                      Bound(distance=1e-8, normal_deg=1e-5, checks=(Check("found", ">=", 0.995),)),
                      measure_grazing),
        StabilityCase("exact tangent rays (double roots)", "cpu",
                      "dyadic rays tangent to a sphere node: the double root at the tangent point",
                      Bound(distance=0.0, normal_deg=0.0, checks=(Check("found", "==", 1.0),)), measure_tangent),
        StabilityCase("cubic double root + simple root", "cpu",
                      "p = k (s-a)^2 (s-b): simple root always, the double root within sqrt(eps) when found",
                      Bound(distance=1e-9, checks=(Check("simple_found", "==", 1.0),
                                                   Check("double_error", "<=", 1e-6))),
                      measure_cubic_double_root),
        StabilityCase("cubic three close roots", "cpu",
                      "roots a, a+delta, a+2 delta (delta 1e-1..1e-3) all found, within the conditioning",
                      Bound(distance=1e-8, checks=(Check("all_three_found", "==", 1.0),
                                                   Check("error_x_delta2", "<=", 1e-15))),
                      measure_cubic_clusters),
        StabilityCase("LOD cut, perspective clip range to 1e-6..1e13", "cpu",
                      "lod_cut (LOD on and off) under huge far / near: the cut of an ordinary range",
                      Bound(checks=(Check("same_cut", "==", 1.0),)), measure_lod_clip_range),
    ]


# ================================================================= fitting
FIT_TOLERANCE = 3e-3  # relative to the scan's diagonal
FIT_VIEWS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def _rendered_points(model: SlimModel, center, radius: float, size: int = 48):
    """Hit positions of orthographic reference renders from the six axis
    directions, and the NaN/Inf count of their buffers."""
    points, bad = [], 0
    for d in FIT_VIEWS:
        up = (0.0, 0.0, 1.0) if d[1] != 0 else (0.0, 1.0, 0.0)
        cam = Camera.framing(np.asarray(center, dtype=np.float64), 1.1 * radius, size, size,
                             projection="orthographic", direction=d, up=up)
        buffers = raycast.render(model, cam, dtype=np.float64)
        bad += buffer_garbage(buffers)
        points.append(buffers["position"][buffers["mask"]])
    return np.concatenate(points), bad


def measure_fit(points, normals, shape, clean, clean_normals, interior=None, **fit_kw) -> Measurement:
    """Fit, then measure the rendered surface against the true `shape`:
    distance_worst (rendered pixels from six views, / the true diagonal),
    `holes` (share of clean true points, `interior` ones if given, with no
    rendered surface within 4 tolerances along their normal), `growth`
    (model diagonal / true diagonal: outliers must not inflate it)."""
    from slim_addon.core.fit import fit_points
    from slim_addon.core.fit.metrics import surface_distances

    lo, hi = clean.min(axis=0), clean.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    model = fit_points(points, normals, tolerance=fit_kw.pop("tolerance", FIT_TOLERANCE), **fit_kw)
    rendered, bad = _rendered_points(model, 0.5 * (lo + hi), 0.5 * diag)
    m = Measurement(covered=len(rendered), nan_count=bad + int(np.count_nonzero(~np.isfinite(model.coeffs))))
    if len(rendered):
        dist = shape.distance(rendered) / diag
        m.distance_worst = float(dist.max())
        m.extra["distance_p99"] = float(np.percentile(dist, 99))
    tol = float(model.metadata.get("fit", {}).get("tolerance", FIT_TOLERANCE * diag))
    sel = slice(None) if interior is None else interior
    found = surface_distances(model, clean[sel], clean_normals[sel], tol)
    m.extra["holes"] = float(np.mean(~(found <= 4 * tol)))
    m.extra["growth"] = model.diagonal() / diag
    m.extra["nodes"] = model.node_count
    return m


def _sphere_scan(n: int, noise: float = 0.0, seed: int = 1):
    return shapes.sample_scan(shapes.Sphere(), n, noise=noise, seed=seed)


def _fit_sphere_case(name, description, bound, make, **fit_kw) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        pts, nrm = make()
        clean, clean_n = _sphere_scan(400, seed=99)
        return measure_fit(pts, nrm, shapes.Sphere(), clean, clean_n, **dict(fit_kw))
    return StabilityCase(name, "fit", description, bound, measure)


def _fit_plane_case() -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        patch = shapes.PlanePatches([((-1.0, -1.0, 0.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0))])
        pts, nrm = shapes.sample_scan(patch, 1200, seed=4)
        clean, clean_n = shapes.sample_scan(patch, 400, seed=98)
        interior = np.all(np.abs(clean[:, :2]) < 0.8, axis=1)
        return measure_fit(pts, nrm, patch, clean, clean_n, interior=interior)
    # Two of the six views see the square: fewer pixels. Past an open
    # boundary the surface may reach about one point spacing beyond the
    # last samples (the fitter's coverage allowance is 0.6 of the 5th
    # neighbour's distance): sqrt(4 / 1200) = 0.058 = 0.02 of the diagonal.
    spacing = math.sqrt(4.0 / 1200) / math.sqrt(8.0)
    return StabilityCase("fit: coplanar points", "fit", "1200 points on a 2 x 2 square (an open, flat scan)",
                         Bound(distance=4 * FIT_TOLERANCE + spacing, min_covered=300, checks=FIT_CHECKS,
                               info=FIT_BOUND.info), measure)


def _fit_error_case(name, description, make, error) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        from slim_addon.core.fit import fit_points

        pts, nrm = make()
        model = fit_points(pts, nrm, tolerance=FIT_TOLERANCE)
        m = Measurement(covered=model.node_count, nan_count=int(np.count_nonzero(~np.isfinite(model.coeffs))))
        m.extra["nodes"] = model.node_count
        return m
    return StabilityCase(name, "fit", description, Bound(error=error), measure)


def _uneven_sphere():
    pts, nrm = _sphere_scan(30000, seed=3)
    cap = pts[:, 2] > 0.8  # 10 % of the area
    keep = np.r_[np.flatnonzero(cap)[:2000], np.flatnonzero(~cap)[:200]]
    return pts[keep], nrm[keep]


def _outlier_sphere():
    pts, nrm = _sphere_scan(1000)
    rng = np.random.default_rng(5)
    far = rng.normal(size=(10, 3))
    far *= 100 * 2 * math.sqrt(3) / np.linalg.norm(far, axis=1, keepdims=True)  # 100 x the diagonal away
    return np.concatenate([pts, far]), np.concatenate([nrm, rng.normal(size=(10, 3))])


def _flipped_sphere(share: float):
    pts, nrm = _sphere_scan(1000)
    flip = np.random.default_rng(6).random(len(pts)) < share
    return pts, np.where(flip[:, None], -nrm, nrm)


# Closed surfaces must stay closed, within a few tolerances of the truth,
# and far outliers must not inflate the supports (an open flat scan's
# supports already double its box diagonal).
FIT_CHECKS = (Check("holes", "<=", 0.01), Check("growth", "<=", 3.0))
FIT_BOUND = Bound(distance=4 * FIT_TOLERANCE, min_covered=1000, checks=FIT_CHECKS, info=("distance_p99", "nodes"))


def _fit_cases() -> list[StabilityCase]:
    noise = 0.1 * math.sqrt(4 * math.pi / 1000)  # 10 % of the mean point spacing
    noisy = Bound(distance=4 * FIT_TOLERANCE + 4 * noise / (2 * math.sqrt(3)), min_covered=1000,
                  checks=FIT_CHECKS, info=FIT_BOUND.info)
    return [
        _fit_sphere_case("fit: sphere, clean", "1000 exact points and normals on the unit sphere", FIT_BOUND,
                         lambda: _sphere_scan(1000)),
        _fit_plane_case(),
        _fit_error_case("fit: collinear points", "100 points on a line: a clean error, no model",
                        lambda: (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), None), "collinear"),
        _fit_sphere_case("fit: duplicated points", "every point of the clean sphere three times", FIT_BOUND,
                         lambda: tuple(np.concatenate([a] * 3) for a in _sphere_scan(1000))),
        StabilityCase("fit: 5 points", "fit", "5 points on the sphere: a clean error or a model without NaN",
                      Bound(min_covered=0, accept_error="SlimInputError"),
                      lambda env, bound: _fit_small(5)),
        _fit_sphere_case("fit: 10% noise", "Gaussian noise of 10 % of the point spacing (4 sigma allowed)",
                         noisy, lambda: _sphere_scan(1000, noise=noise, seed=2)),
        _fit_sphere_case("fit: wildly uneven density", "2000 points on 10 % of the sphere, 200 on the rest",
                         Bound(distance=6 * FIT_TOLERANCE, min_covered=1000, checks=FIT_CHECKS,
                               info=FIT_BOUND.info), _uneven_sphere),
        _fit_sphere_case("fit: outliers 100x the model size away", "1 % of the points 100 diagonals away",
                         FIT_BOUND, _outlier_sphere),
        _fit_sphere_case("fit: normals missing", "estimated from the points", FIT_BOUND,
                         lambda: (_sphere_scan(1000)[0], None)),
        _fit_sphere_case("fit: normals all flipped", "every given normal points inwards", FIT_BOUND,
                         lambda: _flipped_sphere(1.0)),
        _fit_sphere_case("fit: 30% of the normals flipped", "random normals point inwards", FIT_BOUND,
                         lambda: _flipped_sphere(0.3)),
    ]


def _fit_small(n: int) -> Measurement:
    from slim_addon.core.fit import fit_points

    pts, nrm = _sphere_scan(n)
    model = fit_points(pts, nrm, tolerance=FIT_TOLERANCE)
    rendered, bad = _rendered_points(model, (0, 0, 0), 1.0, size=24)
    m = Measurement(covered=len(rendered), nan_count=bad + int(np.count_nonzero(~np.isfinite(model.coeffs))))
    m.extra["nodes"] = model.node_count
    return m


# ============================================================== polygonizer
def _anchor_node(corner: float) -> SlimModel:
    """A node with no surface in its support (g = 1 + 0.1 x) whose support
    box starts at `corner` - 0.25: it pins the polygonizer's lattice origin
    (bounds - 2 h) to a chosen grid."""
    coeffs = np.zeros((1, N_MONOMIALS))
    coeffs[0, 0], coeffs[0, 1] = 1.0, 0.1
    return SlimModel(np.full((1, 3), corner + 0.25), [0.25], [1], coeffs)


def measure_mesh(model_or_field, resolution, distance, normals=None, relative: bool = False,
                 exclude=None) -> Measurement:
    """Polygonize, then: vertices against the true surface (`distance`(v) /
    diagonal of the mesh), normals against `normals`(v) where given
    (vertices where `exclude`(v) is True are left out of both), topology
    and the smallest triangle area in cell areas."""
    from slim_addon.core.mesh.polygonize import polygonize

    mesh = polygonize(model_or_field, resolution, relative=relative)
    v, f = mesh.vertices, mesh.faces
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    keep = np.ones(len(v), dtype=bool) if exclude is None else ~exclude(v)
    m = Measurement(covered=len(v), nan_count=int(np.count_nonzero(~np.isfinite(v)))
                    + int(np.count_nonzero(~np.isfinite(mesh.normals))))
    m.distance_worst = float(np.max(distance(v[keep]))) / diag
    if normals is not None:
        m.normal_worst = float(np.max(angle_deg(mesh.normals[keep], normals(v[keep]))))
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    m.extra.update(mesh.topology())
    m.extra["min_area"] = float(area.min() / mesh.cell_size ** 2)
    m.extra["faces"] = int(len(f))
    return m


def _mesh_checks(watertight: bool, components: int | None = None, min_area: float | None = 1e-4):
    checks = [Check("nonmanifold_edges", "==", 0), Check("degenerate_faces", "==", 0),
              Check("winding_consistent", "==", True)]
    if watertight:
        checks.append(Check("watertight", "==", True))
    if components is not None:
        checks.append(Check("components", "==", components))
    if min_area is not None:
        checks.append(Check("min_area", ">=", min_area))
    return tuple(checks)


@lru_cache(maxsize=None)
def _thin_ellipsoid(thickness: float) -> SlimModel:
    m = shapes.ellipsoid(axes=(1.0, 1.0, thickness / 2), n_nodes=600, levels=1)
    return m.subset(m.is_leaf)


def _thin_sheet_case(thickness: float) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        shape = shapes.Ellipsoid(axes=(1.0, 1.0, thickness / 2))
        return measure_mesh(_thin_ellipsoid(thickness), 1 / 128, shape.distance,
                            lambda v: shape.normal_at(shape.closest_point(v)), relative=True)

    cells = thickness / 0.0251  # the lattice edge: 1/128 of the supports' diagonal (measured)
    # Normals against Ellipsoid.closest_point (bisection, ~1e-5 degrees).
    bound = Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(True, 1, min_area=1e-12))
    if cells < 1:
        # No lattice plane need fall inside the sheet: then no corner is
        # inside and the polygonizer must say so (or mesh it exactly).
        bound = Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False, min_area=1e-12),
                      accept_error="crosses no lattice cell")
    return StabilityCase(f"polygonize: thin sheet, {cells:.2g} cells thick", "polygonize",
                         f"exact ellipsoid 2 x 2 x {thickness:g}, cells 1/128 of the diagonal", bound, measure)


def _touching_case() -> StabilityCase:
    gap = 1e-6

    def measure(env: Env, bound: Bound) -> Measurement:
        from slim_addon.core.mesh.field import SlimField
        from slim_addon.core.mesh.polygonize import zero_set_distance

        unit = unit_sphere(600)
        reach = 2.0 * float(unit.radii.max())  # nodes of one sphere blend into the other within it
        c = np.array([1.0 + gap / 2, 0.0, 0.0])
        model = _concatenate(unit.transformed(1.0, -c), unit.transformed(1.0, c))

        def distance(v):
            return np.minimum(np.abs(np.linalg.norm(v + c, axis=1) - 1), np.abs(np.linalg.norm(v - c, axis=1) - 1))

        m = measure_mesh(model, 1 / 128, distance, relative=True,
                         exclude=lambda v: np.linalg.norm(v, axis=1) < reach)
        fld = SlimField(model)
        from slim_addon.core.mesh.polygonize import polygonize

        mesh = polygonize(fld, 1 / 128, relative=True)
        m.extra["f_distance"] = float(np.max(zero_set_distance(fld, mesh.vertices))) / mesh.cell_size
        return m

    return StabilityCase("polygonize: near-touching parts", "polygonize",
                         f"two exact unit spheres {gap:g} apart (cells 0.03): vertices on f = 0, two closed parts",
                         Bound(distance=1e-10, checks=_mesh_checks(True) + (Check("f_distance", "<=", 1e-9),),
                               info=("components",)),
                         measure)


def _saddle_case() -> StabilityCase:
    h = 0.0625

    def measure(env: Env, bound: Bound) -> Measurement:
        surface = QuadricSurface(np.diag([1.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0]), 0.0)
        g = np.arange(-0.75, 0.76, 0.125)
        x, y = (a.ravel() for a in np.meshgrid(g, g))
        nodes = quadric_nodes(surface, np.stack([x, y, x * x - y * y], axis=1), 0.25)
        model = _concatenate(nodes, _anchor_node(-2.25))  # lattice origin -2.375 = -38 h: 0 is a lattice point
        return measure_mesh(model, h, surface.distance, surface.normals)

    return StabilityCase("polygonize: saddle point on a lattice point", "polygonize",
                         "z = x^2 - y^2 with its saddle exactly on a lattice corner (h = 1/16)",
                         Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False)), measure)


def _cone_case() -> StabilityCase:
    h = 0.0625

    def measure(env: Env, bound: Bound) -> Measurement:
        surface = QuadricSurface(np.diag([1.0, 1.0, -1.0]), np.zeros(3), 0.0)
        pts = [np.zeros(3)]
        for rho in np.arange(0.125, 0.76, 0.125):
            n = int(math.ceil(2 * math.pi * rho / 0.125))
            th = np.arange(n) * 2 * math.pi / n
            for sz in (1.0, -1.0):
                pts += list(np.stack([rho * np.cos(th), rho * np.sin(th), np.full(n, sz * rho)], axis=1))
        model = _concatenate(quadric_nodes(surface, np.array(pts), 0.25), _anchor_node(-2.25))

        def distance(v):
            return np.abs(np.linalg.norm(v[:, :2], axis=1) - np.abs(v[:, 2])) / math.sqrt(2)

        near_apex = lambda v: np.linalg.norm(v, axis=1) < 2 * h  # noqa: E731  (no normal at the apex)
        m = measure_mesh(model, h, distance)
        m.normal_worst = measure_mesh(model, h, distance, surface.normals, exclude=near_apex).normal_worst
        return m

    # grad f = 0 at the apex: f there is rounding noise (0/0 in each node's
    # distance), several lattice edges put a vertex within 1e-13 of it and
    # their triangles have ~1e-13 cell areas: measured, not ruled out.
    return StabilityCase("polygonize: cone apex on a lattice point", "polygonize",
                         "x^2 + y^2 = z^2, the apex (grad f = 0) exactly on a lattice corner",
                         Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False, 2, min_area=None),
                               info=("min_area",)),
                         measure)


def _polygonize_cases() -> list[StabilityCase]:
    return [_thin_sheet_case(0.04), _thin_sheet_case(0.004), _touching_case(), _saddle_case(), _cone_case()]


# ================================================================ registry
def cases(stages=None) -> list[StabilityCase]:
    """Every case of the given stages (default all), in table order."""
    wanted = STAGES if stages is None else tuple(stages)
    unknown = [s for s in wanted if s not in STAGES]
    if unknown:
        from slim_addon.core.errors import SlimInputError

        raise SlimInputError(f"unknown stability stage(s) {unknown}: choose from {', '.join(STAGES)}")
    out = []
    scenes = _render_scenes()
    if "cpu" in wanted:
        out += _solver_cases()
        out += [cpu_render_case(n, d, cpu_bound, build) for n, d, build, cpu_bound, _ in scenes]
    if "gpu" in wanted:
        out += [gpu_render_case(n, d, gpu_bound, build) for n, d, build, _, gpu_bound in scenes
                if gpu_bound is not None]
    if "fit" in wanted:
        out += _fit_cases()
    if "polygonize" in wanted:
        out += _polygonize_cases()
    return out


def run_case(case: StabilityCase, env: Env | None = None) -> CaseResult:
    env = env or Env()
    if case.stage == "gpu" and env.gpu_render is None:
        return CaseResult(case, None, [], 0.0, skipped="no GPU renderer (needs Blender's gpu module)")
    t0 = time.perf_counter()
    try:
        m = case.measure(env, case.bound)
    except SlimError as exc:  # a clean error: wanted by some cases, a failure elsewhere
        seconds = time.perf_counter() - t0
        text = f"{type(exc).__name__}: {exc}"
        wanted = case.bound.error or case.bound.accept_error
        if wanted and wanted in text:
            return CaseResult(case, None, [], seconds, raised=text)
        return CaseResult(case, None, [f"raised {type(exc).__name__}: {exc}"], seconds)
    failures = judge(m, case.bound)
    if case.bound.error:
        failures.append(f"raised nothing, expected an error with '{case.bound.error}'")
    return CaseResult(case, m, failures, time.perf_counter() - t0)


def run_cases(stages=None, env: Env | None = None, progress=None) -> list[CaseResult]:
    env = env or Env()
    out = []
    for case in cases(stages):
        result = run_case(case, env)
        if progress is not None:
            progress(result)
        out.append(result)
    return out


# ================================================================== report
COLUMNS = ("case", "stage", "covered", "depth worst", "depth ok", "normal worst (deg)", "normal ok",
           "distance worst", "NaN", "other", "bound", "result")


def result_row(r: CaseResult) -> list[str]:
    m = r.measurement
    if m is None:
        status = (f"skipped: {r.skipped}" if r.skipped else
                  f"pass: {r.raised}" if r.passed else "FAIL: " + "; ".join(r.failures))
        return [r.case.name, r.case.stage, "-", "-", "-", "-", "-", "-", "-", "-", r.case.bound.text(), status]
    status = "pass" if r.passed else "FAIL: " + "; ".join(r.failures)
    names = [c.name for c in r.case.bound.checks] + list(r.case.bound.info)
    other = ", ".join(f"{n} {_fmt(_value(m, n))}" for n in dict.fromkeys(names)
                      if n not in ("depth_worst", "normal_worst", "distance_worst"))
    return [r.case.name, r.case.stage, str(m.covered), _fmt(m.depth_worst), _fmt(m.depth_ok), _fmt(m.normal_worst),
            _fmt(m.normal_ok), _fmt(m.distance_worst), str(m.nan_count), other or "-", r.case.bound.text(), status]


def _value(m: Measurement, name: str):
    value = m.extra.get(name, getattr(m, name, None))
    return int(value) if isinstance(value, (bool, np.bool_)) else value


def format_table(results: list[CaseResult], markdown: bool = False) -> str:
    rows = [result_row(r) for r in results]
    if markdown:
        lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join(" --- " for _ in COLUMNS) + "|"]
        lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(c), *(len(row[i]) for row in rows)) if rows else len(c) for i, c in enumerate(COLUMNS)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*COLUMNS), fmt.format(*("-" * w for w in widths))] + [fmt.format(*r) for r in rows])
