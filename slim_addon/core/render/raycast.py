"""The float64 reference ray caster: docs/RENDERING.md, passes 1-3.

The engine works on explicit candidate (ray, node) pairs, so it serves both
camera rendering (`render`: pairs from each node's exact screen rectangle)
and other callers (`trace_pairs`: e.g. the fitter tracing short rays with
candidates from its own spatial query).

Pairs are processed in chunks that hold every pair of their rays, so pass 1
(nearest accepted root per ray) and pass 2 (blend around it) finish inside a
chunk and memory stays bounded by the chunk size, whatever the model size.
The cost is proportional to the number of pairs: for `render`, the sum over
drawn nodes of their rectangles' pixel counts, not nodes x pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import clip_region
from .camera import Camera
from ..errors import SlimInputError
from .intersect import intersect_local, local_rays, node_gradient
from ..model import SlimModel
from .options import KAPPA, RenderOptions
from .screen_bounds import sphere_screen_rects
from .shading import dot3, shade
from ..model.colours import blend, linear_to_srgb
from ..model.pou import pou_weight_from

# Pairs per chunk: small enough that the per-component arrays stay in cache
# (measured fastest at 2^15..2^16) and temporaries stay below ~50 MB even
# for cubic nodes (20 monomials per pair).
CHUNK_PAIRS = 1 << 16


@dataclass
class RayHits:
    """Per-ray results of `trace_pairs` (R rays).  Where hit is False:
    t = inf, position = normal = 0 (t_hat may still be finite: a nearest
    root whose blend weights are all zero)."""

    hit: np.ndarray  # (R,) bool
    t_hat: np.ndarray  # (R,) pass-1 nearest accepted root; inf where none
    t: np.ndarray  # (R,) blended ray parameter: position = origin + t * dir
    position: np.ndarray  # (R, 3) model coordinates
    normal: np.ndarray  # (R, 3) unit
    weight: np.ndarray  # (R,) the weight sum W
    depth: np.ndarray | None = None  # (R,) along the camera's view; with a camera only


@dataclass
class _ChunkResult:
    t_hat: np.ndarray
    t: np.ndarray
    normal: np.ndarray
    weight: np.ndarray
    hit: np.ndarray
    support_pairs: int
    hit_pairs: int
    blended_pairs: int
    color: np.ndarray | None = None  # (n, 3) blended linear colour (0 on misses), with node colours


class _NodeTable:
    """The model's node arrays in column layout ((k, N), C order): gathering
    columns for a chunk's pairs then yields contiguous per-component rows.
    Quadric-only models keep 10 coefficient rows."""

    def __init__(self, model: SlimModel, colors: bool = True):
        self.oriented = model.oriented
        # Node colours (linear RGB) when the model has them and they are drawn.
        self.colors = model.colors if colors else None
        self.centers_t = np.ascontiguousarray(model.centers.T)
        self.radii = model.radii
        self.degrees = model.degrees
        width = 20 if (model.node_count and int(model.degrees.max()) >= 3) else 10
        self.coeffs_t = np.ascontiguousarray(model.coeffs[:, :width].T)


def _take(a_t: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows idx of a column-layout array, as a (P, k) column-major view."""
    return a_t[:, idx].T


def _trace_chunk(table: _NodeTable, origins: np.ndarray, dirs: np.ndarray, t_min: np.ndarray,
                 t_max: np.ndarray, ray: np.ndarray, node: np.ndarray, cull: bool) -> _ChunkResult:
    """Passes 1-3 for rays (n,) given ALL their candidate pairs (ray[k], node[k])."""
    n = len(origins)
    t_hat = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    d_t = np.ascontiguousarray(dirs.T)

    r = table.radii[node]
    lr = local_rays(_take(table.centers_t, node), r, _take(origins.T, ray), _take(d_t, ray))
    lo, hi = t_min[ray], t_max[ray]
    # The ray must cross the support, inside the ray's [t_min, t_max].
    keep = np.flatnonzero((lr.q < 1) & (r * (lr.s0 + lr.h) >= lo) & (r * (lr.s0 - lr.h) <= hi))
    ray, node, r, lo, hi = ray[keep], node[keep], r[keep], lo[keep], hi[keep]
    s0, q, h = lr.s0[keep], lr.q[keep], lr.h[keep]
    m = _take(lr.m.T, keep)
    d_pair = _take(d_t, ray)
    support_pairs = len(ray)

    coeffs = _take(table.coeffs_t, node)
    roots = intersect_local(coeffs, table.degrees[node], m, d_pair, h, lo / r - s0, hi / r - s0, cull)
    sel = np.flatnonzero(roots.accepted.any(axis=1))
    ray, node, r, s0, q = ray[sel], node[sel], r[sel], s0[sel], q[sel]
    m, d_pair, coeffs = _take(m.T, sel), _take(d_pair.T, sel), _take(coeffs.T, sel)
    s, accepted = roots.s[sel], roots.accepted[sel]
    hit_pairs = len(ray)

    # Pass 1: the nearest accepted root of every ray.
    t_roots = np.where(accepted, r[:, None] * (s0[:, None] + np.where(accepted, s, 0.0)), np.inf)
    np.minimum.at(t_hat, ray, t_roots.min(axis=1))

    # Pass 2: each node's accepted root closest to t_hat, if within KAPPA r.
    t_hat_pair = t_hat[ray]
    gap = np.abs(t_roots - t_hat_pair[:, None])
    pick = np.argmin(gap, axis=1)
    rows = np.arange(len(ray))
    gap_j, s_j, t_j = gap[rows, pick], s[rows, pick], t_roots[rows, pick]
    # 1 - rho^2 = (1 - q) - s^2: no cancellation against the support radius.
    one_minus = (1.0 - q) - s_j * s_j
    use = np.flatnonzero((gap_j <= KAPPA * r) & (one_minus > 0))
    ray, t_j, t_hat_pair, one_minus, s_j = ray[use], t_j[use], t_hat_pair[use], one_minus[use], s_j[use]
    node = node[use]
    m, d_pair, coeffs = _take(m.T, use), _take(d_pair.T, use), _take(coeffs.T, use)
    grad = node_gradient(coeffs, m + s_j[:, None] * d_pair)
    grad_len = np.sqrt(np.sum(grad * grad, axis=1))
    ok = grad_len > 0  # a node with grad g = 0 at its hit contributes nothing
    n_j = grad / np.where(ok, grad_len, 1.0)[:, None]
    if not table.oriented:  # node signs are arbitrary: face the viewer
        n_j = np.where((np.sum(n_j * d_pair, axis=1) > 0)[:, None], -n_j, n_j)
    w = np.where(ok, pou_weight_from(one_minus), 0.0)

    weight = np.bincount(ray, w, minlength=n)
    # Blend t relative to t_hat (small numbers); o + t d = eye + S_p / W.
    dt = np.bincount(ray, w * (t_j - t_hat_pair), minlength=n)
    for k in range(3):
        normal[:, k] = np.bincount(ray, w * n_j[:, k], minlength=n)

    # Pass 3: divide; scale S_n first so a tiny (but non-zero) sum survives.
    scale = np.abs(normal).max(axis=1)
    hit = (weight > 0) & (scale > 0)
    normal /= np.where(hit, scale, 1.0)[:, None]
    normal /= np.where(hit, np.sqrt(np.sum(normal * normal, axis=1)), 1.0)[:, None]
    normal[~hit] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t_out = np.where(hit, t_hat + dt / np.where(hit, weight, 1.0), np.inf)
    color = None
    if table.colors is not None:  # the same weights as the normals (model/colours.py)
        color = blend(ray, node, w, table.colors, n)
        color[~hit] = 0.0
    return _ChunkResult(t_hat, t_out, normal, weight, hit, support_pairs, hit_pairs, int(np.count_nonzero(w)),
                        color)


# --------------------------------------------------------------- trace_pairs
def trace_pairs(model: SlimModel, origins, dirs, t_min, t_max, pair_ray, pair_node,
                cull_backfaces: bool, camera: Camera | None = None,
                chunk_pairs: int = CHUNK_PAIRS) -> RayHits:
    """Passes 1-3 of docs/RENDERING.md for R rays x(t) = origin + t dir
    (unit dirs), roots accepted for t_min <= t <= t_max, over the candidate
    pairs (pair_ray[k], pair_node[k]).  The nodes of a ray's pairs are its
    drawn set: a node missing from the pairs is not drawn for that ray (a
    repeated pair counts once).  `camera` only adds `depth`."""
    origins = _as_array("origins", origins, (-1, 3))
    dirs = _as_array("dirs", dirs, origins.shape)
    n_rays = len(origins)
    t_min = _as_array("t_min", t_min, (n_rays,), allow_inf=True, broadcast=True)
    t_max = _as_array("t_max", t_max, (n_rays,), allow_inf=True, broadcast=True)
    if not np.all(np.isfinite(origins)) or not np.all(np.isfinite(dirs)):
        raise SlimInputError("trace_pairs: ray origins and directions must be finite")
    lengths = np.linalg.norm(dirs, axis=1)
    if np.any(np.abs(lengths - 1.0) > 1e-9):
        raise SlimInputError("trace_pairs: ray directions must be unit vectors")
    pair_ray = _as_index("pair_ray", pair_ray, n_rays)
    pair_node = _as_index("pair_node", pair_node, model.node_count)
    if len(pair_ray) != len(pair_node):
        raise SlimInputError(f"trace_pairs: pair_ray ({len(pair_ray)}) and pair_node ({len(pair_node)}) differ in length")

    out = RayHits(np.zeros(n_rays, bool), np.full(n_rays, np.inf), np.full(n_rays, np.inf),
                  np.zeros((n_rays, 3)), np.zeros((n_rays, 3)), np.zeros(n_rays))
    if len(pair_ray):
        # Sort by ray and drop repeated pairs (a node counts once per ray).
        key = pair_ray * max(model.node_count, 1) + pair_node
        if np.any(key[1:] <= key[:-1]):
            key = np.unique(key)
            pair_ray, pair_node = np.divmod(key, max(model.node_count, 1))
        table = _NodeTable(model, colors=False)  # RayHits has no colour: skip the blend
        run_starts = np.flatnonzero(np.r_[True, pair_ray[1:] != pair_ray[:-1]])
        for start, end in _chunks_at_runs(run_starts, len(pair_ray), chunk_pairs):
            ray = pair_ray[start:end]
            rays, local = np.unique(ray, return_inverse=True)
            res = _trace_chunk(table, origins[rays], dirs[rays], t_min[rays], t_max[rays],
                               local, pair_node[start:end], bool(cull_backfaces))
            out.hit[rays], out.t_hat[rays], out.t[rays] = res.hit, res.t_hat, res.t
            out.normal[rays], out.weight[rays] = res.normal, res.weight
    out.position = np.where(out.hit[:, None], origins + np.where(out.hit, out.t, 0.0)[:, None] * dirs, 0.0)
    if camera is not None:
        _, _, fwd = camera.basis()
        depth = dot3(origins - np.array(camera.eye), fwd) + np.where(out.hit, out.t, 0.0) * dot3(dirs, fwd)
        out.depth = np.where(out.hit, depth, np.inf)
    return out


def _chunks_at_runs(run_starts: np.ndarray, total: int, size: int):
    """(start, end) slices of about `size` pairs, cut only where a ray's run
    of pairs begins (one ray with more pairs than `size` is one chunk)."""
    start = 0
    while start < total:
        j = np.searchsorted(run_starts, start + max(size, 1), side="left")
        end = int(run_starts[j]) if j < len(run_starts) else total
        yield start, end
        start = end


def _as_array(name, value, shape, allow_inf=False, broadcast=False):
    try:
        arr = np.asarray(value, dtype=np.float64)
        arr = np.broadcast_to(arr, shape) if broadcast else arr.reshape(shape)
    except (TypeError, ValueError):
        raise SlimInputError(f"trace_pairs: '{name}' must be a float array of shape {shape}") from None
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        raise SlimInputError(f"trace_pairs: '{name}' has non-finite values")
    return arr


def _as_index(name, value, limit):
    arr = np.asarray(value).reshape(-1)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise SlimInputError(f"trace_pairs: '{name}' must hold integers")
    arr = arr.astype(np.int64, copy=False)
    if arr.size and (arr.min() < 0 or arr.max() >= limit):
        raise SlimInputError(f"trace_pairs: '{name}' has indices outside [0, {limit - 1}]")
    return arr


# -------------------------------------------------------------------- render
def drawn_node_ids(model: SlimModel, node_ids=None) -> np.ndarray:
    """The drawn set: the given node ids (validated, duplicates dropped), or
    the model's leaves."""
    if node_ids is None:
        return model.leaf_indices()
    ids = np.asarray(node_ids).reshape(-1)
    if ids.dtype == bool:
        if len(ids) != model.node_count:
            raise SlimInputError(f"node_ids mask has {len(ids)} entries for {model.node_count} nodes")
        return np.flatnonzero(ids)
    if ids.size and not np.issubdtype(ids.dtype, np.integer):
        raise SlimInputError("node_ids must be integer node indices or a boolean mask")
    ids = np.unique(ids.astype(np.int64))
    if ids.size and (ids[0] < 0 or ids[-1] >= model.node_count):
        raise SlimInputError(f"node_ids must lie in [0, {model.node_count - 1}]")
    return ids


def candidate_rects(model: SlimModel, camera: Camera, ids: np.ndarray):
    """Each drawn node's exact screen rectangle (screen_bounds.ScreenRects)."""
    view = camera.view_matrix()
    centers_view = model.centers[ids] @ view[:3, :3].T + view[:3, 3]
    return sphere_screen_rects(centers_view, model.radii[ids], camera.projection_matrix(),
                               camera.width, camera.height, camera.is_perspective, (camera.near, camera.far))


def render(model: SlimModel, camera: Camera, options: RenderOptions | None = None, node_ids=None,
           dtype=np.float32, colors: bool = True) -> dict:
    """Buffers of docs/RENDERING.md, row 0 at the top: mask (H,W) bool,
    depth (H,W) (+inf on misses), position, normal (H,W,3), color (H,W,4),
    weight (H,W); float32 (the contract) unless dtype=np.float64 is asked
    for (tests against analytic truth).  node_ids: the drawn nodes (indices
    or a boolean mask; default the leaves).  A model with node colours is
    shaded with their blend (sRGB-encoded, as the PNG holds display values)
    instead of options.base_color, unless colors=False."""
    return render_with_stats(model, camera, options, node_ids, dtype=dtype, colors=colors)[0]


def render_with_stats(model: SlimModel, camera: Camera, options: RenderOptions | None = None,
                      node_ids=None, chunk_pairs: int = CHUNK_PAIRS, dtype=np.float32,
                      colors: bool = True) -> tuple[dict, dict]:
    """`render` plus counts: nodes, drawn_nodes (on screen), pairs (= sum of
    rectangle areas), support_pairs, hit_pairs, blended_pairs, hit_pixels,
    ms_total."""
    t_start = time.perf_counter()
    options = options or RenderOptions()
    planes = camera.region_planes
    cull = options.culling_for(model.oriented, clipped=planes is not None)
    width, height = camera.width, camera.height
    ids = drawn_node_ids(model, node_ids)
    ids = ids[~clip_region.spheres_outside(planes, model.centers[ids], model.radii[ids])]
    rects = candidate_rects(model, camera, ids)
    on = ~rects.offscreen
    ids = ids[on]
    x0, y0, x1, y1 = rects.x0[on], rects.y0[on], rects.x1[on], rects.y1[on]
    widths = x1 - x0

    buffers = _empty_buffers(height, width, dtype)
    stats = {"nodes": model.node_count, "drawn_nodes": int(len(ids)),
             "pairs": int(np.sum(widths * (y1 - y0))), "support_pairs": 0,
             "hit_pairs": 0, "blended_pairs": 0}

    # The image is cut into tiles of about chunk_pairs pairs (bands of rows;
    # a heavy row alone is split into column ranges).  A tile holds every
    # pair of its pixels, so it is a complete chunk for _trace_chunk.
    row_pairs = np.zeros(height + 1, dtype=np.int64)
    np.add.at(row_pairs, y0, widths)
    np.add.at(row_pairs, y1, -widths)
    row_pairs = np.cumsum(row_pairs)[:height]
    eye = np.array(camera.eye)
    right, up, fwd = camera.basis()
    table = _NodeTable(model, colors)
    for r0, r1, c0, c1 in _tiles(row_pairs, chunk_pairs, width):
        sel = (y0 < r1) & (y1 > r0) & (x0 < c1) & (x1 > c0)
        t_x0 = np.maximum(x0[sel], c0)
        t_y0 = np.maximum(y0[sel], r0)
        t_w = np.minimum(x1[sel], c1) - t_x0
        t_h = np.minimum(y1[sel], r1) - t_y0
        ray, node = _enumerate_pairs(ids[sel], t_x0 - c0, t_y0 - r0, t_w, t_h, c1 - c0)

        origins, dirs = _tile_rays(camera, r0, r1, c0, c1)
        depth0 = dot3(origins - eye, fwd)
        d_fwd = dot3(dirs, fwd)
        t_min = (camera.near - depth0) / d_fwd
        t_max = (camera.far - depth0) / d_fwd
        t_min, t_max = clip_region.ray_interval(planes, origins, dirs, t_min, t_max)
        res = _trace_chunk(table, origins, dirs, t_min, t_max, ray, node, cull)
        for key in ("support_pairs", "hit_pairs", "blended_pairs"):
            stats[key] += getattr(res, key)

        hit = res.hit
        t = np.where(hit, res.t, 0.0)
        tile = (slice(r0, r1), slice(c0, c1))
        shape = (r1 - r0, c1 - c0)
        buffers["mask"][tile] = hit.reshape(shape)
        buffers["weight"][tile] = res.weight.reshape(shape)
        buffers["depth"][tile] = np.where(hit, depth0 + t * d_fwd, np.inf).reshape(shape)
        position = np.where(hit[:, None], origins + t[:, None] * dirs, 0.0)
        buffers["position"][tile] = position.reshape(*shape, 3)
        buffers["normal"][tile] = res.normal.reshape(*shape, 3)
        base = options.base_color if res.color is None else linear_to_srgb(res.color[hit])
        rgb = shade(res.normal[hit], dirs[hit], (right, up, fwd), options.shading, base, options.solid)
        color = np.zeros((len(hit), 4))
        color[hit, :3] = rgb
        color[hit, 3] = 1.0
        buffers["color"][tile] = color.reshape(*shape, 4)

    stats["hit_pixels"] = int(buffers["mask"].sum())
    stats["ms_total"] = (time.perf_counter() - t_start) * 1e3
    return buffers, stats


def _empty_buffers(height: int, width: int, dtype=np.float32) -> dict:
    dtype = np.dtype(dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise SlimInputError(f"render buffers are float32 or float64, not {dtype}")
    return {
        "mask": np.zeros((height, width), dtype=bool),
        "depth": np.full((height, width), np.inf, dtype=dtype),
        "position": np.zeros((height, width, 3), dtype=dtype),
        "normal": np.zeros((height, width, 3), dtype=dtype),
        "color": np.zeros((height, width, 4), dtype=dtype),
        "weight": np.zeros((height, width), dtype=dtype),
    }


def _tiles(row_pairs: np.ndarray, size: int, width: int):
    """(r0, r1, c0, c1) pixel tiles of about `size` pairs: consecutive rows
    grouped into bands; a row with more than `size` pairs on its own is
    split into equal column ranges.  Rows without pairs are skipped."""
    r0, acc = None, 0
    for row, count in enumerate(row_pairs.tolist()):
        if r0 is not None and (count == 0 or count > size or acc + count > size):
            yield r0, row, 0, width
            r0, acc = None, 0
        if count == 0:
            continue
        if count > size:
            parts = min(width, -(-count // size))
            cuts = np.linspace(0, width, parts + 1).round().astype(int)
            for c0, c1 in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
                yield row, row + 1, c0, c1
            continue
        if r0 is None:
            r0 = row
        acc += count
    if r0 is not None:
        yield r0, len(row_pairs), 0, width


def _enumerate_pairs(ids, x0, y0, widths, heights, image_width):
    """(ray, node) for every pixel of every rectangle, rectangle by
    rectangle; ray = local row * image_width + column."""
    counts = widths * heights
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    k = np.arange(total, dtype=np.int64) - np.repeat(starts, counts)
    w_rep = np.repeat(widths, counts)
    row = np.repeat(y0, counts) + k // w_rep
    col = np.repeat(x0, counts) + k % w_rep
    return row * image_width + col, np.repeat(ids, counts)


def _tile_rays(camera: Camera, r0: int, r1: int, c0: int, c1: int):
    """Rays of the pixels [r0, r1) x [c0, c1), flattened row-major
    (Camera.pixel_ndc's pixel centres, computed for these pixels only)."""
    nx = (np.arange(c0, c1) + 0.5) / camera.width * 2 - 1
    ny = 1 - (np.arange(r0, r1) + 0.5) / camera.height * 2
    gx, gy = np.meshgrid(nx, ny)
    o, d = camera.rays_for_ndc(gx, gy)
    return o.reshape(-1, 3), d.reshape(-1, 3)
