"""A SLIM forest flattened for per-frame traversal, with subtree bounds.

`flatten_hierarchy(model)` renumbers the nodes in breadth-first order such
that every level is one contiguous range and the children of every node are
one contiguous range, ordered like their parents.  The LOD cut (lod.py) then
descends level by level with plain slices and range expansions instead of
per-node Python work.

Subtree bounds: a child's support sphere is not always inside its parent's
(fitters grow or shift children freely), so culling a subtree needs a sphere
that holds the supports of the node and of all its descendants.  It keeps
the node's own centre and is computed bottom-up, level by level:

    R_i = max(r_i, max over children j of |c_i - c_j| + R_j)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import SlimModel


@dataclass
class FlatHierarchy:
    """Arrays in breadth-first order ("bfs index"), except `order`."""

    order: np.ndarray  # (N,) int64: bfs index -> original node id
    level_start: np.ndarray  # (L+1,) int64: level k is bfs range [level_start[k], level_start[k+1])
    first_child: np.ndarray  # (N,) int64: bfs index of the first child (valid where child_count > 0)
    child_count: np.ndarray  # (N,) int64
    centers: np.ndarray  # (N, 3) float64
    radii: np.ndarray  # (N,) float64: own support radius
    errors: np.ndarray  # (N,) float64
    bound_radii: np.ndarray  # (N,) float64: subtree bound around the node's own centre
    leaf_order: np.ndarray  # (n_leaves,) int64: bfs indices of the leaves, depth-first
    leaf_lo: np.ndarray  # (N,) int64: the subtree's leaves are leaf_order[leaf_lo:leaf_hi]
    leaf_hi: np.ndarray  # (N,) int64
    uniform_branching: np.ndarray  # (L,) int64: b when every node of level k has b > 0 children, else 0
    leaf_levels: np.ndarray  # (L,) bool: every node of level k is a leaf
    mixed_levels: np.ndarray  # (L,) bool: level k has leaves and inner nodes
    _has_errors: bool | None = field(default=None, repr=False)
    _identity: bool | None = field(default=None, repr=False)

    @property
    def node_count(self) -> int:
        return int(len(self.order))

    @property
    def depth(self) -> int:
        return int(len(self.level_start) - 1)

    @property
    def is_leaf(self) -> np.ndarray:
        return self.child_count == 0

    @property
    def identity_order(self) -> bool:
        """The model's ids already are in this breadth-first order."""
        if self._identity is None:
            self._identity = bool(np.array_equal(self.order, np.arange(len(self.order))))
        return self._identity

    @property
    def has_errors(self) -> bool:
        """Whether any inner node stores a fit error (files without errors
        store zeros, which would make every root look exact)."""
        if self._has_errors is None:
            self._has_errors = bool(np.any(self.errors[self.child_count > 0] > 0))
        return self._has_errors


def flatten_hierarchy(model: SlimModel) -> FlatHierarchy:
    """Breadth-first layout, subtree bounds and depth-first leaf ranges.
    O(N log N); the parents must form a forest (model.levels raises on cycles)."""
    n = model.node_count
    if n == 0:
        z = np.zeros(0, dtype=np.int64)
        return FlatHierarchy(z, np.zeros(1, dtype=np.int64), z, z, np.zeros((0, 3)), np.zeros(0),
                             np.zeros(0), np.zeros(0), z, z, z, z, np.zeros(0, dtype=bool),
                             np.zeros(0, dtype=bool))
    levels = model.levels.astype(np.int64)
    parents = model.parents
    by_level = np.argsort(levels, kind="stable")
    level_sizes = np.bincount(levels)
    level_start = np.zeros(len(level_sizes) + 1, dtype=np.int64)
    np.cumsum(level_sizes, out=level_start[1:])

    # Within a level, sort nodes by their parent's bfs index (stable, so
    # siblings keep their original order): children become contiguous.
    order = by_level.astype(np.int64).copy()
    bfs_of = np.empty(n, dtype=np.int64)
    bfs_of[order[: level_start[1]]] = np.arange(level_start[1])
    for k in range(1, len(level_sizes)):
        lo, hi = level_start[k], level_start[k + 1]
        nodes = order[lo:hi]
        nodes = nodes[np.argsort(bfs_of[parents[nodes]], kind="stable")]
        order[lo:hi] = nodes
        bfs_of[nodes] = np.arange(lo, hi)

    parent_bfs = np.full(n, -1, dtype=np.int64)
    has_parent = parents[order] >= 0
    parent_bfs[has_parent] = bfs_of[parents[order][has_parent]]
    child_count = np.bincount(parent_bfs[has_parent], minlength=n).astype(np.int64)
    # Children of level k sit in level k+1 in parent order, so the first
    # child of each node is an exclusive running sum of the child counts.
    first_child = np.zeros(n, dtype=np.int64)
    for k in range(len(level_sizes) - 1):
        lo, hi = level_start[k], level_start[k + 1]
        cc = child_count[lo:hi]
        first_child[lo:hi] = level_start[k + 1] + np.cumsum(cc) - cc

    centers = model.centers[order]
    radii = model.radii[order]
    errors = model.errors[order]
    bound_radii = _subtree_bound_radii(centers, radii, parent_bfs, level_start)
    leaf_order, leaf_lo, leaf_hi = _leaf_ranges(child_count, parent_bfs, first_child, level_start)
    uniform = np.zeros(len(level_sizes), dtype=np.int64)
    leaf_levels = np.zeros(len(level_sizes), dtype=bool)
    mixed_levels = np.zeros(len(level_sizes), dtype=bool)
    for k in range(len(level_sizes)):
        cc = child_count[level_start[k]:level_start[k + 1]]
        if cc.size and cc[0] > 0 and np.all(cc == cc[0]):
            uniform[k] = cc[0]
        leaf_levels[k] = not np.any(cc)
        mixed_levels[k] = np.any(cc) and not np.all(cc)
    return FlatHierarchy(order, level_start, first_child, child_count, centers, radii, errors,
                         bound_radii, leaf_order, leaf_lo, leaf_hi, uniform, leaf_levels, mixed_levels)


def subtree_bounds(model: SlimModel) -> tuple[np.ndarray, np.ndarray]:
    """(centres (N,3), radii (N,)) of spheres holding each node's support and
    the supports of all its descendants, indexed by original node id."""
    flat = flatten_hierarchy(model)
    radii = np.empty(model.node_count)
    radii[flat.order] = flat.bound_radii
    return model.centers.copy(), radii


def _subtree_bound_radii(centers: np.ndarray, radii: np.ndarray, parent_bfs: np.ndarray,
                         level_start: np.ndarray) -> np.ndarray:
    bound = radii.copy()
    for k in range(len(level_start) - 2, 0, -1):  # deepest level first
        lo, hi = level_start[k], level_start[k + 1]
        par = parent_bfs[lo:hi]  # sorted: children are grouped by parent
        reach = np.linalg.norm(centers[lo:hi] - centers[par], axis=1) + bound[lo:hi]
        group = np.flatnonzero(np.r_[True, par[1:] != par[:-1]])
        heads = par[group]
        bound[heads] = np.maximum(bound[heads], np.maximum.reduceat(reach, group))
    return bound


def _leaf_ranges(child_count: np.ndarray, parent_bfs: np.ndarray, first_child: np.ndarray,
                 level_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth-first numbering of the leaves so that every subtree's leaves are
    one contiguous range of `leaf_order`."""
    n = len(child_count)
    leaf_count = (child_count == 0).astype(np.int64)
    for k in range(len(level_start) - 2, 0, -1):
        lo, hi = level_start[k], level_start[k + 1]
        np.add.at(leaf_count, parent_bfs[lo:hi], leaf_count[lo:hi])
    leaf_lo = np.zeros(n, dtype=np.int64)
    roots = slice(level_start[0], level_start[1])
    leaf_lo[roots] = np.cumsum(leaf_count[roots]) - leaf_count[roots]
    for k in range(1, len(level_start) - 1):
        lo, hi = level_start[k], level_start[k + 1]
        lc = leaf_count[lo:hi]
        before = np.cumsum(lc) - lc  # leaves of earlier nodes in this level
        par = parent_bfs[lo:hi]
        # Offset inside the sibling group: subtract the running sum at the
        # group's first child (bfs index first_child[par]).
        leaf_lo[lo:hi] = leaf_lo[par] + before - before[first_child[par] - lo]
    leaf_hi = leaf_lo + leaf_count
    leaves = np.flatnonzero(child_count == 0)
    leaf_order = np.empty(len(leaves), dtype=np.int64)
    leaf_order[leaf_lo[leaves]] = leaves
    return leaf_order, leaf_lo, leaf_hi


def expand_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of the ranges [starts[i], starts[i] + counts[i])."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(counts)
    return np.arange(total, dtype=np.int64) + np.repeat(starts - (ends - counts), counts)
