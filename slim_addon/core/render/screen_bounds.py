"""Exact screen-space bounding rectangles of spheres (vectorized).

Used by the reference ray caster to pick each node's candidate pixels, and
meant to be ported to the GPU vertex shader (one quad per node) and reused
by LOD culling, so the formula is spelled out here.

View space is OpenGL's: the camera at the origin looking down -z, so a
point at depth D has z = -D.  Only the part of a sphere with depth >= near
is bounded (the rest is never drawn).

Perspective (Mara & McGuire 2013, "2D polyhedral bounds of a clipped,
perspective-projected 3D sphere"): NDC x is P00 * x / (-z) - P02, so the
x-range of the projection is the range of k = x / (-z) over the sphere.
Projecting the ball onto the (x, z) plane gives the disk with centre
(cx, cz) and radius r, and k depends on x and z only, so it suffices to
bound k over the 2D region {disk, z <= -near}.  Its extremes lie at

  - the tangent points of the two lines through the eye touching the
    circle, when the eye is outside it (tt = cx^2 + cz^2 - r^2 > 0, with
    t = sqrt(tt), L2 = cx^2 + cz^2):
        T+- = t / L2 * (t cx -+ r cz,  t cz +- r cx)
    kept only when they are in the region (their z <= -near);
  - the two ends of the chord the near plane cuts, when it cuts the circle:
        (cx +- sqrt(r^2 - (cz + near)^2),  -near).

The bound is min/max of k over these (at most four) candidates; the same
for y with (cy, cz).  It is exact (tight) for the clipped sphere, and it
needs no special case for a sphere that contains the eye or crosses the
eye plane: then the tangent points are missing or clipped, and the chord
ends bound the visible part.  The far plane is not used for clipping (the
bound stays conservative).

Orthographic: NDC x = P00 x + P03 and the x-extent is cx -+ r', where r' = r
if the centre lies between the near and far planes and otherwise the
radius of the circle the nearer clip plane cuts, sqrt(r^2 - dz^2).

A sphere entirely nearer than `near` or farther than `far` is culled.

Pixel rectangles: the projection covers continuous pixel coordinates
px = (ndc_x + 1) / 2 * W and py = (1 - ndc_y) / 2 * H (row 0 at the top);
pixel j is sampled at its centre j + 0.5, so the rectangle holds the pixels
whose centres lie inside (plus PIXEL_MARGIN for rounding):
x0 = ceil(px_min - 0.5), x1 = floor(px_max - 0.5) + 1 (exclusive).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Extra pixels on every side so that rounding in the bound never drops a
# pixel whose ray grazes the sphere.
PIXEL_MARGIN = 1e-6


@dataclass
class NdcBounds:
    x_min: np.ndarray  # (N,) NDC
    x_max: np.ndarray
    y_min: np.ndarray
    y_max: np.ndarray
    culled: np.ndarray  # (N,) bool: nothing of the sphere lies between near and far


@dataclass
class ScreenRects:
    """Pixel ranges [x0, x1) x [y0, y1) (column, row; row 0 at the top),
    clipped to the image, and which spheres draw nothing at all."""

    x0: np.ndarray  # (N,) int64
    y0: np.ndarray
    x1: np.ndarray
    y1: np.ndarray
    offscreen: np.ndarray  # (N,) bool: culled, or an empty rectangle

    @property
    def areas(self) -> np.ndarray:
        return np.where(self.offscreen, 0, (self.x1 - self.x0) * (self.y1 - self.y0))

    def __iter__(self):  # allows x0, y0, x1, y1, off = sphere_screen_rects(...)
        return iter((self.x0, self.y0, self.x1, self.y1, self.offscreen))


def clip_planes(projection_matrix: np.ndarray, perspective: bool) -> tuple[float, float]:
    """(near, far) distances recovered from an OpenGL projection matrix."""
    a, b = projection_matrix[2, 2], projection_matrix[2, 3]
    if perspective:  # a = -(f+n)/(f-n), b = -2fn/(f-n)
        return b / (a - 1.0), b / (a + 1.0)
    # a = -2/(f-n), b = -(f+n)/(f-n)
    return (b + 1.0) / a, (b - 1.0) / a


def _perspective_axis(ca: np.ndarray, cz: np.ndarray, r: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
    """Range of k = a / (-z) over {disk (ca, cz; r), z <= -near}, per row."""
    l2 = ca * ca + cz * cz
    tt = l2 - r * r
    outside = tt > 0
    t = np.sqrt(np.where(outside, tt, 0.0))
    l2_safe = np.where(outside, l2, 1.0)
    k_min = np.full(ca.shape, np.inf)
    k_max = np.full(ca.shape, -np.inf)

    for sign in (1.0, -1.0):
        ta = t * (t * ca - sign * r * cz) / l2_safe
        tz = t * (t * cz + sign * r * ca) / l2_safe
        ok = outside & (tz <= -near)
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(ok, ta / np.where(ok, -tz, 1.0), np.nan)
        k_min = np.fmin(k_min, k)
        k_max = np.fmax(k_max, k)

    dz = cz + near  # centre's offset from the near plane (z = -near)
    chord2 = r * r - dz * dz
    cut = chord2 >= 0
    half = np.sqrt(np.where(cut, chord2, 0.0))
    for end in (ca - half, ca + half):
        k = np.where(cut, end / near, np.nan)
        k_min = np.fmin(k_min, k)
        k_max = np.fmax(k_max, k)
    return k_min, k_max


def sphere_ndc_bounds(centers_view: np.ndarray, radii: np.ndarray, projection_matrix: np.ndarray,
                      perspective: bool, clip: tuple[float, float] | None = None) -> NdcBounds:
    """NDC bounds (x, y) of spheres given in view space, clipped at near.
    clip: the (near, far) distances when the caller knows them; recovering
    them from the matrix loses far (or near, orthographic) once far/near
    approaches 1/eps (a far of -inf then culls everything)."""
    c = np.asarray(centers_view, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    proj = np.asarray(projection_matrix, dtype=np.float64)
    near, far = clip_planes(proj, perspective) if clip is None else (float(clip[0]), float(clip[1]))
    cx, cy, cz = c[:, 0], c[:, 1], c[:, 2]
    culled = (cz - r > -near) | (cz + r < -far)

    if perspective:
        kx_min, kx_max = _perspective_axis(cx, cz, r, near)
        ky_min, ky_max = _perspective_axis(cy, cz, r, near)
        # ndc = P00 k - P02 (P02 = 0 for a centred frustum)
        x_min, x_max = proj[0, 0] * kx_min - proj[0, 2], proj[0, 0] * kx_max - proj[0, 2]
        y_min, y_max = proj[1, 1] * ky_min - proj[1, 2], proj[1, 1] * ky_max - proj[1, 2]
    else:
        depth = -cz
        beyond = np.where(depth < near, near - depth, np.where(depth > far, depth - far, 0.0))
        rr = np.sqrt(np.maximum(r * r - beyond * beyond, 0.0))
        x_min, x_max = proj[0, 0] * (cx - rr) + proj[0, 3], proj[0, 0] * (cx + rr) + proj[0, 3]
        y_min, y_max = proj[1, 1] * (cy - rr) + proj[1, 3], proj[1, 1] * (cy + rr) + proj[1, 3]

    bad = culled | np.isnan(x_min) | np.isnan(y_min)
    return NdcBounds(x_min, x_max, y_min, y_max, bad)


def sphere_screen_rects(centers_view: np.ndarray, radii: np.ndarray, projection_matrix: np.ndarray,
                        width: int, height: int, perspective: bool,
                        clip: tuple[float, float] | None = None) -> ScreenRects:
    """Pixel rectangles of spheres (see the module docstring)."""
    b = sphere_ndc_bounds(centers_view, radii, projection_matrix, perspective, clip)
    big = 4.0 * (width + height)  # keep far-off bounds in integer range

    def pixel_range(lo_px, hi_px, size):
        lo_px = np.clip(np.nan_to_num(lo_px, nan=big), -big, big)
        hi_px = np.clip(np.nan_to_num(hi_px, nan=-big), -big, big)
        first = np.ceil(lo_px - 0.5 - PIXEL_MARGIN).astype(np.int64)
        last = np.floor(hi_px - 0.5 + PIXEL_MARGIN).astype(np.int64) + 1
        return np.clip(first, 0, size), np.clip(last, 0, size)

    x0, x1 = pixel_range((b.x_min + 1) * 0.5 * width, (b.x_max + 1) * 0.5 * width, width)
    y0, y1 = pixel_range((1 - b.y_max) * 0.5 * height, (1 - b.y_min) * 0.5 * height, height)
    offscreen = b.culled | (x1 <= x0) | (y1 <= y0)
    zero = np.zeros_like(x0)
    return ScreenRects(np.where(offscreen, zero, x0), np.where(offscreen, zero, y0),
                       np.where(offscreen, zero, x1), np.where(offscreen, zero, y1), offscreen)
