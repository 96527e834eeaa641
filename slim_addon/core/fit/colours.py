"""Node colours from a scan's vertex colours, in one vectorized pass after
the fit (pipeline.fit_scan, tiles.fit_tiled).

Every node, leaves and inner nodes alike (an LOD cut keeps its colours),
gets a robust weighted mean of the colours of the scan points inside its
support: weights are the partition-of-unity weight the renderers blend the
node with, w = (1 - rho^2)^2, rho = |p - c| / r (core/model/colours.py), so
the points a node's surface is drawn over count most; then ROBUST_PASSES
reweightings by w / (1 + (e / s)^2), e the point's colour distance to the
current mean and s = ROBUST_SCALE x the weighted mean of e (plus a floor of
one 8-bit step), so a few stray colours (a passer-by, a specular glint) move
the mean little.

Cost: a node at octree level L is averaged over a fixed random sample of
the points of SAMPLE_PER_NODE x (nodes at level L) points (all points when
that is more), so a level costs about as many pairs as it has nodes times
SAMPLE_PER_NODE, whatever the scan size; nodes whose sample holds fewer than
MIN_SAMPLES points in their support are averaged over all points.  A node
with no point in its support (rare: a repair leaf) takes the colour of the
point nearest its centre.  Colours are linear RGB in [0, 1], float64.
"""

from __future__ import annotations

import numpy as np

from ..model import SlimModel
from ..model.colours import pou_weight
from .spatial import PointIndex

# Sample points per node of a level: supports overlap 5-20 fold, so a node's
# support holds ~500-1000 sample points (torus sample, 1M points: median 584
# to 948 per level).  With independent uniform noise as every point's colour
# (the worst case) the sampled means differed from the all-point means by
# 0.010 median, 0.055 max, in 1/20 of the time (2.7 s against 61 s, two
# shared cores); coherent scan colours differ far less.
SAMPLE_PER_NODE = 64
# A node with fewer sample points than this in its support is averaged over all points.
MIN_SAMPLES = 16
# Reweightings of the robust mean, and the width of its Cauchy weight in
# mean colour deviations: two passes settle it (a third moves < 1/1000).
ROBUST_PASSES = 2
ROBUST_SCALE = 2.0
_FLOOR = 1.0 / 255.0  # the Cauchy width never drops below one 8-bit step
_NODE_BATCH = 4096  # nodes queried at once: bounds the pairs held in memory
_SEED = 20240515  # the fixed sample order: the same scan gives the same colours


def node_colours(model: SlimModel, points: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """(N, 3) linear RGB per node of `model` from the scan points and their
    linear colours (both in model units / (P, 3))."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    colors = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    n = model.node_count
    out = np.zeros((n, 3))
    if n == 0 or len(points) == 0:
        return out
    order = np.random.default_rng(_SEED).permutation(len(points))
    ladder: dict[int, tuple[PointIndex, np.ndarray]] = {}

    def index_for(size: int) -> tuple[PointIndex, np.ndarray]:
        # Sample sizes P / 4^k (a few indexes in all, ~4/3 P points).
        k = max(0, int(np.floor(np.log(len(points) / max(size, 1)) / np.log(4.0))))
        if k not in ladder:
            ids = order[:max(1, len(points) >> (2 * k))] if k else np.arange(len(points))
            ladder[k] = (PointIndex(points[ids]), ids)
        return ladder[k]

    levels = model.levels
    done = np.zeros(n, dtype=bool)
    for level in np.unique(levels):
        nodes = np.flatnonzero(levels == level)
        index, ids = index_for(SAMPLE_PER_NODE * len(nodes))
        few = _average(model, nodes, index, ids, colors, out, MIN_SAMPLES if len(ids) < len(points) else 1)
        done[nodes[~few]] = True
        if few.any() and len(ids) < len(points):
            full, all_ids = index_for(len(points))
            empty = _average(model, nodes[few], full, all_ids, colors, out, 1)
            done[nodes[few][~empty]] = True
    if not done.all():
        lost = np.flatnonzero(~done)
        full, all_ids = index_for(len(points))
        _, nearest = full.nearest(model.centers[lost])[:2]
        nearest = np.asarray(nearest)
        ok = nearest >= 0
        out[lost[ok]] = colors[all_ids[nearest[ok]]]
    return np.clip(out, 0.0, 1.0)


def _average(model, nodes, index: PointIndex, ids, colors, out, min_points: int) -> np.ndarray:
    """Robust means of `nodes` over the index's points into out[nodes];
    returns the mask of nodes with fewer than min_points points (or no
    weight), whose rows are left unset."""
    short = np.zeros(len(nodes), dtype=bool)
    for s in range(0, len(nodes), _NODE_BATCH):
        batch = nodes[s:s + _NODE_BATCH]
        r = model.radii[batch]
        offsets, item, d2 = index.radius_query(model.centers[batch], r, return_distance=True)
        count = np.diff(offsets)
        q = np.repeat(np.arange(len(batch)), count)
        w0 = pou_weight(d2 / r[q] ** 2)
        c = colors[ids[item]]
        mean = _weighted_mean(q, w0, c, len(batch))
        w = w0
        for _ in range(ROBUST_PASSES):
            e = np.linalg.norm(c - mean[q], axis=1)
            spread = np.bincount(q, w * e, minlength=len(batch)) / np.maximum(
                np.bincount(q, w, minlength=len(batch)), 1e-300)
            scale = ROBUST_SCALE * spread + _FLOOR
            w = w0 / (1.0 + (e / scale[q]) ** 2)
            mean = _weighted_mean(q, w, c, len(batch))
        total = np.bincount(q, w0, minlength=len(batch))
        bad = (count < min_points) | ~(total > 0)
        out[batch[~bad]] = mean[~bad]
        short[s:s + len(batch)] = bad
    return short


def _weighted_mean(q: np.ndarray, w: np.ndarray, c: np.ndarray, count: int) -> np.ndarray:
    total = np.bincount(q, w, minlength=count)
    mean = np.stack([np.bincount(q, w * c[:, k], minlength=count) for k in range(3)], axis=1)
    return mean / np.where(total > 0, total, 1.0)[:, None]
