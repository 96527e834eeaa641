"""What an artist sees of a fitted surface, measured on rendered buffers:
pinholes (background showing through a closed surface) and normal jumps
between neighbouring pixels (dimples, creases the scan does not have).

Both work on the buffers of docs/RENDERING.md from either renderer: the
CPU reference (`core.render.raycast.render`) or the GPU's read-back, so the
same function counts both (issue 19).  Pure numpy.

    pinholes(mask)                  background pixels in small enclosed regions
    normal_jumps(mask, normal, position, pixel)
                                    angle between neighbouring pixels' normals
    jump_figure(angles)             the figure the scan table shows (p99.9, degrees)
    scan_normals_at(points, normals, position)
                                    the scan's own normal field at the same pixels
"""

from __future__ import annotations

import numpy as np

# An enclosed background region of at most this many pixels is a pinhole;
# larger ones are openings the shape has (a torus's hole, the gap under an
# arm), which a closed fit must keep.
PINHOLE_MAX_PIXELS = 16
# Neighbouring pixels whose surface points lie farther apart than this many
# pixel sizes are on different parts of the surface (an occlusion edge):
# their normals may differ by anything, so they are not a "jump".
SAME_SHEET_PIXELS = 3.0
# Dimples cover a small share of a view: the 99.9th percentile sees a
# handful of them per 100K pixels (p99 would not), the maximum only the worst.
JUMP_PERCENTILE = 99.9


def background_regions(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label the background (~mask) by 4-connected regions: (labels (H, W),
    -1 on surface pixels; enclosed (H, W) bool: background pixels whose
    region touches no image border)."""
    m = np.asarray(mask, dtype=bool)
    h, w = m.shape
    bg = ~m
    lab = np.where(bg, np.arange(h * w).reshape(h, w), -1)
    big = h * w
    while True:
        cur = np.where(bg, lab, big)
        new = cur.copy()
        new[1:, :] = np.minimum(new[1:, :], np.where(bg[:-1, :], cur[:-1, :], big))
        new[:-1, :] = np.minimum(new[:-1, :], np.where(bg[1:, :], cur[1:, :], big))
        new[:, 1:] = np.minimum(new[:, 1:], np.where(bg[:, :-1], cur[:, :-1], big))
        new[:, :-1] = np.minimum(new[:, :-1], np.where(bg[:, 1:], cur[:, 1:], big))
        new = np.where(bg, new, -1)
        flat = new.reshape(-1)
        # Pointer jumping: a label is a pixel index whose own label is smaller.
        flat[bg.reshape(-1)] = flat[flat[bg.reshape(-1)]]
        if np.array_equal(new, lab):
            break
        lab = new
    border = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    enclosed = bg & ~np.isin(lab, border[border >= 0])
    return lab, enclosed


def pinholes(mask: np.ndarray, max_pixels: int = PINHOLE_MAX_PIXELS) -> int:
    """Background pixels in enclosed regions of at most max_pixels: where
    the view sees through a surface that should be closed."""
    lab, enclosed = background_regions(mask)
    if not enclosed.any():
        return 0
    _, counts = np.unique(lab[enclosed], return_counts=True)
    return int(counts[counts <= max_pixels].sum())


def normal_jumps(mask: np.ndarray, normal: np.ndarray, position: np.ndarray, pixel: float) -> np.ndarray:
    """Angles (degrees) between the normals of horizontally and vertically
    neighbouring surface pixels on the same sheet (surface points within
    SAME_SHEET_PIXELS x `pixel`, the pixel's size in model units)."""
    m = np.asarray(mask, dtype=bool)
    n = np.asarray(normal, dtype=np.float64)
    p = np.asarray(position, dtype=np.float64)
    out = []
    for a, b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        both = m[a] & m[b]
        na, nb = n[a][both], n[b][both]
        near = np.linalg.norm(p[a][both] - p[b][both], axis=1) <= SAME_SHEET_PIXELS * pixel
        la = np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1)
        ok = near & (la > 0)
        cos = np.einsum("ij,ij->i", na[ok], nb[ok]) / la[ok]
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.concatenate(out) if out else np.zeros(0)


def jump_figure(angles: np.ndarray) -> float:
    """The table's normal-jump figure: the JUMP_PERCENTILE-th percentile of
    the neighbouring-pixel angles, degrees (0 for no pairs)."""
    a = np.asarray(angles, dtype=np.float64)
    return float(np.percentile(a, JUMP_PERCENTILE)) if a.size else 0.0


def scan_normals_at(index, normals: np.ndarray, position: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The scan's own normal field at rendered pixels: the normal of the
    scan point nearest each pixel's surface point (`index`: a
    core.fit.spatial.PointIndex of the scan's points), so normal_jumps on
    it is the same measure on the scan at the same pixels (its jumps come
    from the scan's own curvature and sampling, not the fit's)."""
    out = np.zeros(np.shape(position), dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if m.any():
        _, i = index.nearest(np.asarray(position, dtype=np.float64)[m])
        out[m] = np.asarray(normals, dtype=np.float64)[i]
    return out
