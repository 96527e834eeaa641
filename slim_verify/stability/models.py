"""Exact models for the cases: quadric nodes, plane grids, the unit sphere,
an ellipsoid, a cubic of three sheets, and the cameras framing them."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_MONOMIALS
from slim_addon.core.render.camera import Camera

from .. import shapes
from .base import IMAGE
from .truth import QuadricSurface, SheetsSurface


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
