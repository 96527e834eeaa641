"""How far a fitted model's RENDERED surface is from the scan, both ways.

    surface_distances(model, points, normals, tolerance)
        scan -> surface: from every input point x to the surface the renderer
        shows (docs/RENDERING.md, the ray-based partition of unity over the
        drawn nodes), measured along a short ray through x along its normal
        with raycast.trace_pairs.
    invented_surface(model, points, faces=None, ...)
        surface -> scan: render the model from 14 directions with
        raycast.render and measure every hit pixel's distance to the scan
        (its triangles for a mesh, its points for a cloud).  Surface far
        from any data is invented (filled holes, stray sheets).
    summarize(distances[, points]) -> {"rms", "p99", "max", ...[, "worst"]}
        with points: where the worst point is and how far (worst_point).
"""

from __future__ import annotations

import math

import numpy as np

from ..render.camera import Camera
from ..model import SlimModel
from ..render.options import RenderOptions
from .sphere_index import SphereIndex
from .spatial import PointIndex
from .triangle_index import TriangleIndex

# Segment half-lengths tried in turn, in tolerances: the short one sees the
# surface where the fit is good, the long ones measure the misses.
REACH_STEPS = (4.0, 32.0)
# 6 axis directions + 8 cube diagonals.
VIEW_DIRECTIONS = tuple(
    [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    + [(x, y, z) for x in (1, -1) for y in (1, -1) for z in (1, -1)])


def surface_distances(model: SlimModel, points: np.ndarray, normals: np.ndarray, tolerance: float,
                      node_ids=None, both_sides: bool = True) -> np.ndarray:
    """(N,) distance from each point to the rendered surface along its
    normal line (inf where no surface lies within REACH_STEPS[-1] x
    tolerance).

    The outside ray starts at x + reach n and goes along -n: it enters an
    oriented solid, so back-face culling stays as the renderer has it.  With
    both_sides, an inside ray from x - reach n along +n (culling off: it
    leaves the solid) is traced too and the nearer rendered point counts: a
    point that another part of the scan hides along its normal (a fold, a
    crease) is measured from the side it can be seen from.  Points neither
    ray meets are traced again with culling off and longer reaches."""
    x = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 3)
    length = np.linalg.norm(n, axis=1)
    n = n / np.where(length > 0, length, 1.0)[:, None]
    out = np.full(len(x), np.inf)
    from ..render.raycast import drawn_node_ids

    ids = drawn_node_ids(model, node_ids)
    if len(x) == 0 or len(ids) == 0:
        return out
    spheres = SphereIndex(model.centers[ids], model.radii[ids])
    todo = np.flatnonzero(length > 0)
    for i, steps in enumerate(REACH_STEPS):
        if todo.size == 0:
            break
        reach = steps * tolerance
        cull = model.oriented and i == 0
        d = _trace_normal_lines(model, ids, spheres, x[todo], n[todo], reach, cull)
        if both_sides:
            d = np.minimum(d, _trace_normal_lines(model, ids, spheres, x[todo], -n[todo], reach, False))
        elif i == 0 and model.oriented:
            d = np.where(np.isfinite(d), d, _trace_normal_lines(model, ids, spheres, x[todo], n[todo], reach, False))
        found = np.isfinite(d)
        out[todo[found]] = d[found]
        todo = todo[~found]
    return out


def _trace_normal_lines(model, ids, spheres, x, n, reach, cull) -> np.ndarray:
    """Distance from x to the rendered point on the ray x + reach n -> x -
    reach n (inf where the segment meets no surface)."""
    from ..render.raycast import trace_pairs

    out = np.full(len(x), np.inf)
    a = x + reach * n
    b = x - reach * n
    step = 100_000
    for lo in range(0, len(x), step):
        sl = slice(lo, lo + step)
        seg, sph = spheres.segment_pairs(a[sl], b[sl])
        if seg.size == 0:
            continue
        hits = trace_pairs(model, a[sl], -n[sl], 0.0, 2.0 * reach, seg, ids[sph], cull)
        d = np.abs(hits.t - reach)
        ok = hits.hit & np.isfinite(d)
        out[lo + np.flatnonzero(ok)] = d[ok]
    return out


def summarize(distances: np.ndarray, points: np.ndarray | None = None) -> dict:
    """rms / mean / max over the finite distances, p99 over all of them
    (nearest rank, so unmatched points count as infinitely far), and how
    many are unmatched.  With the points measured, also "worst"
    (worst_point): where the farthest one lies."""
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    fin = np.isfinite(d)
    out = {"count": int(d.size), "unmatched": int((~fin).sum())}
    if points is not None and d.size:
        out["worst"] = worst_point(d, points)
    if d.size == 0:
        return {**out, "rms": 0.0, "mean": 0.0, "p99": 0.0, "max": 0.0}
    f = d[fin]
    rank = max(0, int(math.ceil(0.99 * d.size)) - 1)
    out["p99"] = float(np.sort(d)[rank])
    out["rms"] = float(np.sqrt(np.mean(f * f))) if f.size else math.inf
    out["mean"] = float(f.mean()) if f.size else math.inf
    out["max"] = float(f.max()) if f.size else math.inf
    return out


def worst_point(distances: np.ndarray, points: np.ndarray) -> dict:
    """The scan point farthest from the rendered surface: its index,
    position (model units) and distance.  An unmatched point (no surface
    within the longest reach along its normal line: a hole, a lost thin
    part) is worse than any matched one; it reads distance None and
    unmatched True (JSON has no infinity)."""
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    miss = np.flatnonzero(~np.isfinite(d))
    i = int(miss[0]) if miss.size else int(np.argmax(d))
    return {"index": i, "position": [float(v) for v in pts[i]],
            "distance": None if miss.size else float(d[i]), "unmatched": bool(miss.size)}


def view_cameras(model: SlimModel, resolution: int = 256, directions=VIEW_DIRECTIONS) -> list[Camera]:
    """Orthographic cameras framing the model's leaves from each direction."""
    lo, hi = model.bounds(leaves_only=True)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    cams = []
    for d in directions:
        up = (0.0, 0.0, 1.0) if abs(d[1]) > 0 and d[0] == 0 and d[2] == 0 else (0.0, 1.0, 0.0)
        cams.append(Camera.framing(centre, radius, resolution, resolution, projection="orthographic",
                                   direction=d, up=up))
    return cams


def invented_surface(model: SlimModel, points: np.ndarray, faces: np.ndarray | None = None,
                     resolution: int = 256, reach: float | None = None, node_ids=None,
                     directions=VIEW_DIRECTIONS) -> np.ndarray:
    """Distance from every rendered surface pixel (all views together) to
    the scan: its triangles when `faces` is given, else its points.  inf
    where farther than `reach` (default 5% of the model's diagonal)."""
    from ..render.raycast import render

    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if reach is None:
        reach = 0.05 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    tri = TriangleIndex(pts, faces) if faces is not None and len(faces) else None
    index = None if tri is not None else PointIndex(pts)
    out = []
    for cam in view_cameras(model, resolution, directions):
        buf = render(model, cam, RenderOptions(), node_ids=node_ids, dtype=np.float64)
        pos = buf["position"][buf["mask"]]
        if pos.size == 0:
            continue
        if tri is not None:
            out.append(tri.distance(pos, reach))
        else:
            out.append(index.nearest(pos, max_distance=reach)[0])
    return np.concatenate(out) if out else np.zeros(0)
