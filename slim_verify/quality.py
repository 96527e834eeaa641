"""What an artist sees of a fitted surface, measured on rendered buffers:
pinholes (background showing through a closed surface) and normal jumps
between neighbouring pixels (dimples, creases the scan does not have).

Both work on the buffers of docs/RENDERING.md from either renderer: the
CPU reference (`core.render.raycast.render`) or the GPU's read-back, so the
same function counts both (issue 19).  Pure numpy.

    pinholes(mask, scan_mask=None)  background pixels in small enclosed regions
                                    (where the scan's own render is surface)
    mesh_mask(camera, vertices, faces)
                                    the pixels a triangle mesh covers (its own
                                    silhouette: where a closed scan is opaque)
    normal_jumps(mask, normal, position, pixel)
                                    angle between neighbouring pixels' normals
    jump_figure(angles)             the figure the scan table shows (p99.9, degrees)
    scan_normals_at(points, normals, position)
                                    the scan's own normal field at the same pixels
    view_figures(model, points, normals, faces, resolution)
                                    all of it over the 14 standard views of the
                                    CPU reference: the scan table's figures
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


def pinholes(mask: np.ndarray, max_pixels: int = PINHOLE_MAX_PIXELS, scan_mask: np.ndarray | None = None) -> int:
    """Background pixels in enclosed regions of at most max_pixels: where
    the view sees through a surface that should be closed.  With scan_mask
    (the scan mesh's own coverage at the same camera, mesh_mask) only
    pixels whose 3 x 3 neighbourhood the scan covers count: a small opening
    the scan itself has (fertility's thin gaps between its handles seen
    edge-on, 56 pixels over the 14 views at 256^2), and its silhouette
    shifted by up to the tolerance, is no pinhole."""
    lab, enclosed = background_regions(mask)
    if not enclosed.any():
        return 0
    ids, counts = np.unique(lab[enclosed], return_counts=True)
    small = enclosed & np.isin(lab, ids[counts <= max_pixels])
    if scan_mask is not None:
        small &= _eroded(np.asarray(scan_mask, dtype=bool))
    return int(small.sum())


def _eroded(m: np.ndarray) -> np.ndarray:
    """Pixels whose 3 x 3 neighbourhood is all True (False at the border)."""
    out = np.zeros_like(m)
    core = np.ones((m.shape[0] - 2, m.shape[1] - 2), dtype=bool)
    for dy in range(3):
        for dx in range(3):
            core &= m[dy:dy + m.shape[0] - 2, dx:dx + m.shape[1] - 2]
    out[1:-1, 1:-1] = core
    return out


def mesh_mask(camera, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixel centres that some triangle of the mesh covers
    seen from `camera` (a core.render.camera.Camera; the scan in model
    units).  Triangles are rasterized in batches of similar screen size:
    each tests the pixel centres of its bounding box (edge functions)."""
    h, w = camera.height, camera.width
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    clip = np.c_[v, np.ones(len(v))] @ (camera.projection_matrix() @ camera.view_matrix()).T
    ndc = clip[:, :2] / clip[:, 3:4]
    px = np.stack([(ndc[:, 0] + 1) * 0.5 * w - 0.5, (1 - ndc[:, 1]) * 0.5 * h - 0.5], axis=1)
    tri = px[f]  # (F, 3, 2): column, row
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, [w, h]).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1)), -1, [w - 1, h - 1]).astype(np.int64)
    size = np.maximum(hi - lo + 1, 0)
    out = np.zeros((h, w), dtype=bool)
    live = np.flatnonzero((size > 0).all(axis=1))
    klass = np.ceil(np.log2(np.maximum(size[live].max(axis=1), 1))).astype(np.int64)
    for k in np.unique(klass):
        n = 1 << int(k)
        for part in np.array_split(live[klass == k], max(1, len(live) * n * n // 4_000_000)):
            oy, ox = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            cx = lo[part, 0][:, None] + ox.ravel()[None, :]
            cy = lo[part, 1][:, None] + oy.ravel()[None, :]
            a, b, c = tri[part, 0], tri[part, 1], tri[part, 2]
            e = [((q[:, 0:1] - p[:, 0:1]) * (cy - p[:, 1:2]) - (q[:, 1:2] - p[:, 1:2]) * (cx - p[:, 0:1]))
                 for p, q in ((a, b), (b, c), (c, a))]
            inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
            inside &= (cx <= hi[part, 0][:, None]) & (cy <= hi[part, 1][:, None])
            out[cy[inside], cx[inside]] = True
    return out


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


def view_figures(model, points: np.ndarray, normals: np.ndarray, faces: np.ndarray | None = None,
                 resolution: int = 256) -> dict:
    """Over the 14 standard views of the CPU reference render at
    `resolution`: pinhole pixels (counted where the scan's own mesh covers
    the pixel when `faces` is given, so its own openings do not count), and
    the normal-jump figure of the fit and of the scan's normals at the same
    pixels (degrees, jump_figure)."""
    from slim_addon.core.fit import metrics
    from slim_addon.core.fit.spatial import PointIndex
    from slim_addon.core.render.options import RenderOptions
    from slim_addon.core.render.raycast import render

    index = PointIndex(points)
    holes, fit_jumps, scan_jumps = 0, [], []
    for cam in metrics.view_cameras(model, resolution):
        buf = render(model, cam, RenderOptions(), dtype=np.float64)
        scan_mask = None if faces is None else mesh_mask(cam, points, faces)
        holes += pinholes(buf["mask"], scan_mask=scan_mask)
        pixel = cam.ortho_height / cam.height
        fit_jumps.append(normal_jumps(buf["mask"], buf["normal"], buf["position"], pixel))
        own = scan_normals_at(index, normals, buf["position"], buf["mask"])
        scan_jumps.append(normal_jumps(buf["mask"], own, buf["position"], pixel))
    return {"pinholes": holes, "jump_fit": jump_figure(np.concatenate(fit_jumps)),
            "jump_scan": jump_figure(np.concatenate(scan_jumps))}
