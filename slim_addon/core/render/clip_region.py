"""The view's clipping region (Blender's Alt+B), cut exactly along each ray.

A region is up to MAX_PLANES half-spaces n . x + w >= 0 (Blender's
RegionView3D.clip_planes convention: gl_ClipDistance = dot(plane, (x, 1))
and a point is clipped where it is negative). Their intersection is convex,
so each ray meets it in one interval of its parameter: the CPU reference
intersects the ray's [t_min, t_max] with it (raycast.render), and the GPU
passes do the same per fragment on the depth window of their roots
(gpu_shaders/slim_intersect.glsl, depth_window). A surface cut open shows
what lies behind the cut, as a mesh clipped by Blender does; nodes whose
support lies entirely outside one plane are left out of the frame.

Planes are stored normalised (|n| = 1), so w is a signed distance.
"""

from __future__ import annotations

import numpy as np

from ..errors import SlimInputError

MAX_PLANES = 6  # Blender's RegionView3D.clip_planes holds six


def as_planes(planes) -> np.ndarray | None:
    """(k, 4) float64 unit-normal planes, or None for no region (None or
    an empty list). Bad input raises SlimInputError."""
    if planes is None:
        return None
    try:
        p = np.array(planes, dtype=np.float64)
    except (TypeError, ValueError):
        raise SlimInputError("clip planes must be lists of four numbers (a, b, c, d)") from None
    if p.size == 0:
        return None
    if p.ndim != 2 or p.shape[1] != 4 or not 1 <= len(p) <= MAX_PLANES:
        raise SlimInputError(f"clip planes must be 1..{MAX_PLANES} rows of four numbers (a, b, c, d), "
                             f"got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise SlimInputError("clip planes must be finite numbers")
    n = np.linalg.norm(p[:, :3], axis=1)
    if not np.all(n > 0):
        raise SlimInputError("a clip plane's normal (a, b, c) must not be zero")
    return p / n[:, None]


def box_planes(lo, hi) -> np.ndarray:
    """The six planes that keep the axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    eye = np.eye(3)
    return np.concatenate([np.c_[eye, -lo], np.c_[-eye, hi]])


def transformed(planes: np.ndarray | None, matrix) -> np.ndarray | None:
    """The planes in the coordinates x' of points x = matrix @ (x', 1)
    (world planes -> an object's local space with its matrix_world):
    plane . (M x', 1) = (plane @ M) . (x', 1)."""
    if planes is None:
        return None
    return as_planes(np.asarray(planes, dtype=np.float64) @ np.asarray(matrix, dtype=np.float64))


def ray_interval(planes: np.ndarray | None, origins: np.ndarray, dirs: np.ndarray, t_min: np.ndarray,
                 t_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[t_min, t_max] of rays origins + t dirs, narrowed to the region
    (empty intervals come back with t_min > t_max)."""
    t_min = np.array(t_min, dtype=np.float64)
    t_max = np.array(t_max, dtype=np.float64)
    if planes is None:
        return t_min, t_max
    for n_x, n_y, n_z, w in planes:
        a = origins[:, 0] * n_x + origins[:, 1] * n_y + origins[:, 2] * n_z + w  # at t = 0
        b = dirs[:, 0] * n_x + dirs[:, 1] * n_y + dirs[:, 2] * n_z
        with np.errstate(divide="ignore", invalid="ignore"):
            t_cross = -a / b
        t_min = np.where(b > 0, np.maximum(t_min, t_cross), t_min)
        t_max = np.where(b < 0, np.minimum(t_max, t_cross), t_max)
        parallel_out = (b == 0) & (a < 0)
        t_min = np.where(parallel_out, np.inf, t_min)
    return t_min, t_max


def spheres_outside(planes: np.ndarray | None, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: the sphere lies entirely outside some plane of the region."""
    if planes is None:
        return np.zeros(len(radii), dtype=bool)
    signed = centers @ planes[:, :3].T + planes[:, 3]  # (N, k) signed distances
    return np.any(signed < -radii[:, None], axis=1)


def contains(planes: np.ndarray | None, points: np.ndarray) -> np.ndarray:
    """(N,) bool: the points lie inside the region (all planes >= 0)."""
    if planes is None:
        return np.ones(len(points), dtype=bool)
    return np.all(points @ planes[:, :3].T + planes[:, 3] >= 0, axis=1)
