"""Analytic truth: ray-quadric and ray-sheet roots in extended precision,
and the buffers the renderer must show for a model that is exactly such
a surface inside its supports."""

from __future__ import annotations

import numpy as np

from slim_addon.core.mesh.field import SupportIndex
from slim_addon.core.model import SlimModel
from slim_addon.core.render import raycast
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.options import KAPPA, RenderOptions

from .base import LONG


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
