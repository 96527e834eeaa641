"""Packing SLIM nodes into RGBA32F texture rows (pure numpy, no gpu).

The paper's Fig. 4, modernised. Node i occupies `stride` consecutive texels
of one row of the node texture, laid out as contract.NODE_TEXELS says (the
vertex shader reads the same table through SLIM_TEXEL_* defines):

    texel 0      centre - anchor (x, y, z), radius
    texel 1      k0..k3      (1, x, y, z)
    texel 2, 3   k4..k11     (xx, yy, zz, xy, yz, zx, xxx, yyy)   degree >= 2
    texel 4, 5   k12..k19    (zzz, xxy, xxz, yyx, yyz, zzx, zzy, xyz)  degree 3

(monomial order of core/model/polynomial.py), zero past a node's degree, so
the stride is 2, 4 or 6 texels for a model whose highest degree is 1, 2 or 3.
Rows hold `nodes_per_row` nodes and are at most 16384 texels wide.

Centres are stored relative to the model's anchor (its bounding-box centre)
so float32 keeps their precision far from the origin; the eye is expressed
relative to the same anchor in float64 on the CPU. Each node's coefficients
are divided by their largest magnitude: a positive factor changes neither
the roots, nor the sign of p', nor the gradient's direction, and it keeps
foreign files' arbitrary gradient scales inside float32's range.

The drawn node set is a separate one-channel index texture (instance ->
node id, exact in float32 up to 2^24 nodes): LOD cuts and leaf subsets
replace it without touching the node texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import SlimInputError
from ..core.model import SlimModel
from .contract import FIRST_COEFF_TEXEL, STRIDE_FOR_DEGREE, TEXEL_INDEX

MAX_TEXTURE_SIDE = 16384
MAX_INDEXED_NODES = 1 << 24  # float32 represents every integer below this


@dataclass
class NodeTexture:
    data: np.ndarray  # (rows, width, 4) float32
    stride: int  # texels per node
    nodes_per_row: int
    max_degree: int
    anchor: np.ndarray  # (3,) float64, model coordinates
    box_lo: np.ndarray  # (3,) float64 bounding box of the supports, relative to the anchor
    box_hi: np.ndarray

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])


@dataclass
class IndexTexture:
    data: np.ndarray  # (rows, width) float32 node ids, zero padded
    width: int
    count: int  # instances


def rows_for(count: int, per_row_max: int) -> tuple[int, int]:
    """(items per row, rows) for `count` items, at most `per_row_max` a row."""
    per_row = max(1, min(count, per_row_max))
    rows = max(1, -(-count // per_row))
    return per_row, rows


def pack_nodes(model: SlimModel) -> NodeTexture:
    """The node texture of every node of `model` (see the module docstring)."""
    n = model.node_count
    max_degree = int(model.degrees.max()) if n else 1
    stride = STRIDE_FOR_DEGREE[max_degree]
    per_row, rows = rows_for(n, MAX_TEXTURE_SIDE // stride)
    if rows > MAX_TEXTURE_SIDE:
        raise SlimInputError(f"model has {n} nodes: more than the GPU node texture holds "
                             f"({MAX_TEXTURE_SIDE // stride * MAX_TEXTURE_SIDE} at degree {max_degree})")
    lo, hi = model.bounds()
    anchor = 0.5 * (lo + hi)

    # float32 from the start: each value is computed in float64 and rounded
    # once on assignment, as a float64 array's astype would (half the memory).
    texels = np.zeros((rows * per_row, stride, 4), dtype=np.float32)
    sphere = TEXEL_INDEX["SPHERE"]
    texels[:n, sphere, :3] = model.centers - anchor
    texels[:n, sphere, 3] = model.radii
    coeff_texels = stride - FIRST_COEFF_TEXEL
    coeffs = model.coeffs[:, :4 * coeff_texels]
    scale = np.abs(coeffs).max(axis=1, initial=0.0) if n else np.zeros(0)
    scale = np.where(scale > 0, scale, 1.0)
    texels[:n, FIRST_COEFF_TEXEL:, :] = (coeffs / scale[:, None]).reshape(n, coeff_texels, 4)
    data = texels.reshape(rows, per_row * stride, 4)
    return NodeTexture(data, stride, per_row, max_degree, anchor, lo - anchor, hi - anchor)


def pack_index(node_ids: np.ndarray, node_count: int) -> IndexTexture:
    """The index texture of the drawn nodes `node_ids` (ints in [0, node_count))."""
    ids = np.asarray(node_ids)
    if ids.ndim != 1:
        raise SlimInputError(f"node_ids must be a 1-D array of node indices, got shape {ids.shape}")
    if ids.size and not np.issubdtype(ids.dtype, np.integer):
        raise SlimInputError(f"node_ids must be integers, got {ids.dtype}")
    if ids.size and (ids.min() < 0 or ids.max() >= node_count):
        raise SlimInputError(f"node_ids must lie in [0, {node_count}), got [{ids.min()}, {ids.max()}]")
    if node_count > MAX_INDEXED_NODES:
        raise SlimInputError(f"the GPU renderer indexes at most {MAX_INDEXED_NODES} nodes, model has {node_count}")
    count = int(ids.size)
    width, rows = rows_for(count, MAX_TEXTURE_SIDE)
    data = np.zeros(width * rows, dtype=np.float32)
    data[:count] = ids
    return IndexTexture(data.reshape(rows, width), width, count)
