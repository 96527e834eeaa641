"""How far a node's normals turn from those of the leaves it stands in for.

The LOD cut's shading bound (issue 16): a coarser node may be drawn instead
of its subtree only where its normals stay close to the leaves' (what an
all-leaves frame shows), whatever its projected size.  Per node, in degrees:

- every node gets an *anchor*: its centre moved onto its own zero set by
  two Newton steps, with its own unit normal there (`node_anchors`);
- a node with at most DIRECT_LEAVES leaves below it is compared with each
  of them directly: the angle between its normal at the leaf's anchor and
  the leaf's own normal there, maximised over the leaves (180 where a leaf's
  anchor lies outside the node's support: it cannot stand in there);
- a larger node is compared with its children's anchors and adds their own
  deviation (the triangle inequality: a bound, coarser than the direct
  measure, so such nodes stand in only on smooth parts);
- leaves deviate by 0.  Nodes or leaves without a usable anchor (no zero
  set near the centre, no gradient) give their ancestors 180.

For models whose node signs are not consistent (`model.oriented` False)
normals are compared up to sign, as pass 2 flips them to face the viewer.

The direct comparison costs one gradient per (node, leaf below it) pair,
about log_branching(DIRECT_LEAVES) pairs per leaf; the figures are computed
once per model (LodCutter caches them with the hierarchy).
"""

from __future__ import annotations

import numpy as np

from ..model import SlimModel
from ..model.polynomial import coefficient_columns, evaluate_jet
from .hierarchy import FlatHierarchy, expand_ranges

# Subtrees up to this many leaves are compared with their leaves directly:
# three octree levels (8^3), four of a quadtree. Above it the bound adds up
# per level, which forbids most stand-ins there (and those nodes project to
# hundreds of leaves, far below any sensible pixel threshold only when the
# model is a few pixels across).
DIRECT_LEAVES = 512
# An anchor further than this (local units) from the centre is not the
# node's own surface (the zero set barely enters the support).
ANCHOR_REACH = 0.75
NEWTON_STEPS = 2
UNUSABLE = 180.0
_CHUNK = 400_000  # pairs per gather: (chunk, 20) float64 coefficient rows, ~64 MB


def node_anchors(columns: np.ndarray, centers: np.ndarray, radii: np.ndarray):
    """(points (n, 3) in model units, unit normals (n, 3), usable (n,) bool):
    each node's centre taken onto its zero set by NEWTON_STEPS Newton steps
    in its local frame, and its normal there. columns: the (C, n)
    coefficient columns in use (polynomial.coefficient_columns, stacked)."""
    columns = tuple(columns)
    u = np.zeros((len(centers), 3))
    for _ in range(NEWTON_STEPS):
        jet = evaluate_jet(columns, u, order=1)
        gn2 = jet.gradient_norm2
        step = np.where(gn2 > 1e-24, jet.value / np.where(gn2 > 1e-24, gn2, 1.0), 0.0)
        u = u - step[:, None] * jet.gradient
    jet = evaluate_jet(columns, u, order=1)
    gn = np.sqrt(jet.gradient_norm2)
    usable = (gn > 1e-12) & (np.linalg.norm(u, axis=1) <= ANCHOR_REACH) & (np.abs(jet.value) <= 1e-3 * gn)
    normals = jet.gradient / np.where(gn > 1e-12, gn, 1.0)[:, None]
    return centers + radii[:, None] * u, normals, usable


def normal_deviation(flat: FlatHierarchy, model: SlimModel) -> np.ndarray:
    """(N,) degrees per node in bfs order (see the module doc)."""
    n = flat.node_count
    deviation = np.zeros(n)
    if n == 0:
        return deviation
    # The columns in use, each contiguous: pairs gather only those (a
    # quadric model's 10 of 20), once per column.
    # (One transposed copy of the gathered rows: faster than stacking the
    # strided columns one by one, 0.7 against 1.2 s at a million nodes.)
    gathered = model.coeffs[flat.order]
    coeffs = np.ascontiguousarray(gathered[:, :len(coefficient_columns(gathered))].T)
    points, normals, usable = node_anchors(coeffs, flat.centers, flat.radii)
    signed = bool(model.oriented)
    leaves_below = flat.leaf_hi - flat.leaf_lo
    inner = flat.child_count > 0
    direct = np.flatnonzero(inner & (leaves_below <= DIRECT_LEAVES))
    _direct_deviation(flat, coeffs, points, normals, usable, signed, direct, deviation)
    above = inner.copy()
    above[direct] = False
    _bounded_deviation(flat, coeffs, points, normals, usable, signed, above, deviation)
    return np.minimum(deviation, UNUSABLE)


def _angles(coeffs, owner, centers, radii, points, reference, signed: bool) -> np.ndarray:
    """Angle (degrees) between the normal of node `owner` (per row; coeffs
    the (C, N) columns) at `points` and `reference` (unit rows); UNUSABLE
    where the point is outside the node's support or the node has no
    gradient there."""
    u = (points - centers[owner]) / radii[owner][:, None]
    grad = evaluate_jet([column[owner] for column in coeffs], u, order=1, with_value=False).gradient
    gn = np.linalg.norm(grad, axis=1)
    cos = np.einsum("ij,ij->i", grad, reference) / np.where(gn > 1e-12, gn, 1.0)
    if not signed:
        cos = np.abs(cos)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    bad = (gn <= 1e-12) | (np.einsum("ij,ij->i", u, u) >= 1.0)
    return np.where(bad, UNUSABLE, angle)


def _direct_deviation(flat, coeffs, points, normals, usable, signed, nodes, deviation) -> None:
    """Nodes compared with every leaf below them, whole nodes per chunk of
    about _CHUNK pairs (each node's maximum is one reduce)."""
    counts = flat.leaf_hi[nodes] - flat.leaf_lo[nodes]
    ends = np.cumsum(counts)
    start = 0
    while start < len(nodes):
        before = int(ends[start - 1]) if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, before + _CHUNK, side="right")))
        part, cnt = nodes[start:stop], counts[start:stop]
        leaves = flat.leaf_order[expand_ranges(flat.leaf_lo[part], cnt)]
        owner = np.repeat(part, cnt)
        angle = _angles(coeffs, owner, flat.centers, flat.radii, points[leaves], normals[leaves], signed)
        angle[~usable[leaves]] = UNUSABLE
        deviation[part] = np.maximum.reduceat(angle, np.cumsum(cnt) - cnt)
        start = stop


def _bounded_deviation(flat, coeffs, points, normals, usable, signed, mask, deviation) -> None:
    """Nodes above DIRECT_LEAVES: max over children of (angle at the child's
    anchor + the child's deviation), deepest level first."""
    for k in range(flat.depth - 2, -1, -1):
        lo, hi = int(flat.level_start[k]), int(flat.level_start[k + 1])
        nodes = lo + np.flatnonzero(mask[lo:hi])
        if not nodes.size:
            continue
        cnt = flat.child_count[nodes]
        kids = expand_ranges(flat.first_child[nodes], cnt)
        owner = np.repeat(nodes, cnt)
        angle = _angles(coeffs, owner, flat.centers, flat.radii, points[kids], normals[kids], signed)
        angle = np.where(usable[kids], angle + deviation[kids], UNUSABLE)
        deviation[nodes] = np.maximum.reduceat(angle, np.cumsum(cnt) - cnt)
