"""Normals for point clouds that have none: local PCA, then one consistent
orientation propagated over the k-nearest-neighbour graph.

Orientation follows Hoppe et al. 1992 in spirit (grow from a confident seed
along the most reliable edges first), vectorized as a wavefront: each round
orients every unoriented neighbour of the current front by a confidence-
weighted vote of its oriented neighbours.  Edges are trusted in stages
(confidence thresholds), and an edge's confidence is |n_i . n_j| times how
tangential it is, so an edge that jumps across a thin sheet (along the
normal) is used last.
"""

from __future__ import annotations

import numpy as np

from ..errors import SlimInputError
from .spatial import PointIndex

DEFAULT_K = 12
_STAGES = (0.85, 0.6, 0.3, 0.0)


def estimate_normals(points: np.ndarray, k: int = DEFAULT_K, index: PointIndex | None = None,
                     neighbours: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented unit normals (N, 3) by PCA of the k nearest neighbours, and
    a planarity score (N,) in [0, 1] (1 - 3 * smallest/total variance; 0 for
    isotropic or degenerate neighbourhoods)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    if n < 3:
        raise SlimInputError(f"need at least 3 points to estimate normals, got {n}")
    if neighbours is None:
        index = index or PointIndex(p)
        _, neighbours = index.knn(p, min(k, n))
    nb = np.where(neighbours >= 0, neighbours, np.arange(n)[:, None])
    normals = np.empty((n, 3))
    score = np.empty(n)
    step = 200_000
    for lo in range(0, n, step):
        q = p[nb[lo:lo + step]]  # (B, k, 3)
        d = q - q.mean(axis=1, keepdims=True)
        cov = np.einsum("bki,bkj->bij", d, d)
        w, v = np.linalg.eigh(cov)
        normals[lo:lo + step] = v[:, :, 0]
        total = w.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = 1.0 - 3.0 * w[:, 0] / total
        score[lo:lo + step] = np.where(total > 0, np.clip(s, 0.0, 1.0), 0.0)
    return normals, score


def orient_normals(points: np.ndarray, normals: np.ndarray, k: int = DEFAULT_K,
                   index: PointIndex | None = None, neighbours: np.ndarray | None = None
                   ) -> tuple[np.ndarray, int]:
    """Flip normals so neighbours agree; returns (oriented normals, number of
    graph components).  Each component's seed is its most extreme point along
    a coordinate axis, oriented to face away from the component (outwards for
    closed scans, up/towards the open side for terrain and single views)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.array(normals, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    if n == 0:
        return nrm, 0
    if neighbours is None:
        index = index or PointIndex(p)
        _, neighbours = index.knn(p, min(k + 1, n))
    src, dst, conf = _edges(p, nrm, neighbours)
    # CSR adjacency of the symmetric graph (src is sorted by construction).
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=offsets[1:])
    agree = np.sign(np.einsum("ij,ij->i", nrm[src], nrm[dst]))

    label = connected_components(n, src, dst)
    seeds, seed_sign = _seeds(p, nrm, label)
    sign = np.zeros(n, dtype=np.int8)  # 0 = not oriented yet
    sign[seeds] = seed_sign
    front = seeds
    for threshold in _STAGES:
        _propagate(front, sign, offsets, dst, conf, agree, threshold)
        front = np.flatnonzero(sign != 0)
    sign[sign == 0] = 1  # unreachable only through exact-zero confidence: keep as is
    return nrm * sign[:, None].astype(np.float64), int(len(seeds))


def connected_components(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Component label (the smallest member index) of every vertex, by
    hooking roots onto smaller roots and pointer jumping (O(log n) rounds)."""
    label = np.arange(n)
    while True:
        ls, ld = label[src], label[dst]
        diff = ls != ld
        if not diff.any():
            return label
        np.minimum.at(label, np.maximum(ls[diff], ld[diff]), np.minimum(ls[diff], ld[diff]))
        while True:
            jumped = label[label]
            if np.array_equal(jumped, label):
                break
            label = jumped


def _edges(p: np.ndarray, nrm: np.ndarray, neighbours: np.ndarray):
    """Symmetric, deduplicated k-NN edges (sorted by source) and their
    confidence |n_i . n_j| * (1 - |edge along the normal|)."""
    n, k = neighbours.shape
    src = np.repeat(np.arange(n), k)
    dst = neighbours.ravel()
    keep = (dst >= 0) & (dst != src)
    src, dst = src[keep], dst[keep]
    key = np.unique(np.concatenate([src * n + dst, dst * n + src]))
    s, d = key // n, key % n
    e = p[d] - p[s]
    el = np.linalg.norm(e, axis=1)
    cos = np.einsum("ij,ij->i", nrm[s], nrm[d])
    mean_n = nrm[s] + nrm[d] * np.where(cos >= 0, 1.0, -1.0)[:, None]
    mean_len = np.linalg.norm(mean_n, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.abs(np.einsum("ij,ij->i", e, mean_n)) / (el * mean_len)
    along = np.where((el > 0) & (mean_len > 0), np.clip(along, 0.0, 1.0), 0.0)
    return s, d, np.abs(cos) * (1.0 - along)


def _seeds(p: np.ndarray, nrm: np.ndarray, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per component: of its six axis-extreme points, the one whose normal is
    most aligned with that axis, signed to point away from the component."""
    roots, inv = np.unique(label, return_inverse=True)
    best = np.zeros(len(roots), dtype=np.int64)
    best_score = np.full(len(roots), -1.0)
    best_sign = np.ones(len(roots), dtype=np.int8)
    for axis in range(3):
        for direction in (1.0, -1.0):
            order = np.lexsort((direction * p[:, axis], inv))
            last = np.r_[inv[order][1:] != inv[order][:-1], True]
            extreme = order[last]  # one per component, in component order
            comp = direction * nrm[extreme, axis]
            better = np.abs(comp) > best_score
            best[better] = extreme[better]
            best_score[better] = np.abs(comp[better])
            best_sign[better] = np.where(comp[better] >= 0, 1, -1)
    return best, best_sign


def _propagate(front, sign, offsets, dst, conf, agree, threshold) -> None:
    """Wavefront over edges with conf >= threshold until it stops growing;
    each newly reached vertex takes the confidence-weighted vote of the
    oriented vertices that reached it."""
    while front.size:
        counts = offsets[front + 1] - offsets[front]
        total = int(counts.sum())
        if total == 0:
            return
        e = np.repeat(offsets[front] - (np.cumsum(counts) - counts), counts) + np.arange(total)
        target = dst[e]
        ok = (sign[target] == 0) & (conf[e] >= threshold)
        if not ok.any():
            return
        e, target = e[ok], target[ok]
        src_sign = np.repeat(sign[front], counts)[ok]
        new, inv = np.unique(target, return_inverse=True)
        vote = np.bincount(inv, weights=conf[e] * agree[e] * src_sign, minlength=len(new))
        sign[new] = np.where(vote >= 0, 1, -1).astype(np.int8)
        front = new
