"""What a node costs the GPU passes, so that the LOD cut never draws a
stand-in dearer than the leaves it replaces (issue 16).

Each drawn node is one billboard: a fixed cost (its vertices, its triangle
set-up, the fragments a tiny quad still occupies) plus one run of the
fragment shader per pixel of its quad, and the cubic branch of that shader
(bracketed Newton on up to three monotone pieces) costs more than the
closed-form quadratic one.  In units of one quadric fragment:

    cost = NODE_COST[degree] + FRAGMENT_COST[degree] * (side + PAD_PIXELS)^2

with `side` the quad's side in pixels, 2 r k / depth (perspective) or
2 r k (orthographic), k the cut's pixels per view unit.  The constants come
from `python -m bench.lod_cost` (GPU passes 1 and 2 over one-degree subsets
of the bunny fit and a synthetic torus at five zooms, Mesa llvmpipe on 2
cores; it prints the measured ratios next to these).  Only ratios matter
to the cut, and only where a node's cost and its leaves' are close; a GPU
with other ratios moves that boundary.

All the leaves below a node are priced at one scale s (pixels per model
unit), which makes their total four precomputed sums per node:

    sum_j N_j + f_j (2 r_j s + p)^2 = A + p^2 B + 2 p s C + s^2 D,
    A = sum N_j,  B = sum f_j,  C = sum f_j 2 r_j,  D = sum f_j (2 r_j)^2.
"""

from __future__ import annotations

import numpy as np

from .hierarchy import FlatHierarchy

# Fixed cost of one node by degree, in quadric fragments (about 3 us for a
# quadric node against 0.06 us per quadric fragment; cubic nodes 1.7 times).
NODE_COST = {1: 48.0, 2: 48.0, 3: 84.0}
# Per-fragment cost by degree (linear nodes run the quadratic branch; the
# cubic branch's bracketed Newton about 4.8 times the closed form).
FRAGMENT_COST = {1: 1.0, 2: 1.0, 3: 4.8}
# Pixels added to a quad's side: partial pixels on both edges and the 2x2
# fragment groups rasterisers shade together.
PAD_PIXELS = 2.0


def _per_degree(table: dict, degrees) -> np.ndarray:
    lookup = np.zeros(max(table) + 1)
    for degree, value in table.items():
        lookup[degree] = value
    return lookup[np.abs(np.asarray(degrees, dtype=np.int64))]


def node_terms(degrees) -> np.ndarray:
    """(2, N): each node's fixed cost and its per-fragment cost."""
    return np.vstack([_per_degree(NODE_COST, degrees), _per_degree(FRAGMENT_COST, degrees)])


def leaf_sums(flat: FlatHierarchy, terms: np.ndarray) -> np.ndarray:
    """(4, N) rows A, B, C, D (module doc) per bfs node over the leaves
    below it (a leaf: itself), from prefix sums over the depth-first leaf
    order; `terms` is node_terms in bfs order."""
    leaves = flat.leaf_order
    fixed, per_fragment = terms[0][leaves], terms[1][leaves]
    side = 2.0 * flat.radii[leaves]
    prefix = np.zeros((4, len(leaves) + 1))
    for row, values in enumerate((fixed, per_fragment, per_fragment * side, per_fragment * side * side)):
        np.cumsum(values, out=prefix[row, 1:])
    return prefix[:, flat.leaf_hi] - prefix[:, flat.leaf_lo]


def own_cost(fixed, per_fragment, radius, scale):
    """Cost of drawing nodes themselves; scale = pixels per model unit at
    each node (array or scalar)."""
    side = 2.0 * radius * scale
    side += PAD_PIXELS
    return fixed + per_fragment * side * side


def leaves_cost(a, b, c, d, scale):
    """Cost of drawing the leaves below nodes instead (sums from leaf_sums)."""
    return a + PAD_PIXELS * PAD_PIXELS * b + 2.0 * PAD_PIXELS * scale * c + scale * scale * d


def drawn_cost(model, ids, view) -> float:
    """Total cost of drawing nodes `ids` of `model` in `view` (a cut.ViewSpec),
    each at its nearest depth (clamped at the near plane), with the cut's own
    scales: for checks and the bench's predicted speed-ups."""
    ids = np.asarray(ids, dtype=np.int64)
    radii = model.radii[ids]
    sigma = view.length_scale()
    scale = view.pixels_per_unit() * sigma
    if view.perspective:
        depth = -(model.centers[ids] @ view.model_view[2, :3] + view.model_view[2, 3])
        scale = scale / np.maximum(depth - sigma * radii, view.near_depth())
    fixed, per_fragment = node_terms(model.degrees[ids])
    return float(np.sum(own_cost(fixed, per_fragment, radii, scale)))
