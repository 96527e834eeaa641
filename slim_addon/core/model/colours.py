"""Node colours: the one owner of how a SLIM model's colours are stored,
converted and blended.

A model may carry `colors`, an (N, 3) float64 array of linear RGB in
[0, 1], one row per node (leaves and inner nodes alike, so an LOD cut keeps
its colours); None means the model has no colours and costs nothing.

Scan colours are display colours: PLY uchar (and text 0-255) values are
sRGB-encoded, so readers decode them to linear at read (`srgb_to_linear`);
renderers that write display values (the reference ray caster's PNG) encode
them back (`linear_to_srgb`).  Both are the IEC 61966-2-1 curves.

At a surface point the colour is the partition-of-unity blend of the nodes
drawn there, with the very weights the normals are blended with
(docs/RENDERING.md, w_i = (1 - rho_i^2)^2):

    colour(x) = sum_i w_i c_i / sum_i w_i            (`blend`)

The reference ray caster (render/raycast.py) passes its pass-2 weights, the
render mesh (mesh/render_mesh.py) the field's weights at its vertices
(`blend_at_points`).
"""

from __future__ import annotations

import numpy as np

from ..errors import SlimValidationError
from .pou import pou_weight  # the blend's weight (colours use the normals' weights)

__all__ = ["blend", "blend_at_points", "check_colors", "first_bad_color", "linear_to_srgb", "pou_weight", "srgb_to_linear"]


def srgb_to_linear(values) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (float64, clipped to [0, 1])."""
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(values) -> np.ndarray:
    """Linear values in [0, 1] to sRGB-encoded ones (float64, clipped)."""
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1.0 / 2.4) - 0.055)


def check_colors(colors, n: int) -> np.ndarray | None:
    """The model's colour array as (n, 3) float64 (or None); raises
    SlimValidationError naming the node of the first bad value."""
    if colors is None:
        return None
    c = np.asarray(colors, dtype=np.float64)
    if c.shape != (n, 3):
        raise SlimValidationError(f"field 'colors' has shape {c.shape}, expected {(n, 3)}")
    bad = first_bad_color(c)
    if bad is not None:
        row, finite = bad
        raise SlimValidationError(f"node {row}: field 'colors' is not finite" if not finite else
                                  f"node {row}: field 'colors' must be linear RGB in [0, 1], got {c[row].tolist()}")
    return c


def first_bad_color(c: np.ndarray) -> tuple[int, bool] | None:
    """(row, finite) of the first row of (n, 3) colours that is not finite
    or not in [0, 1] (finite tells which), or None when all are good."""
    bad = np.flatnonzero(~np.all(np.isfinite(c), axis=1))
    if bad.size:
        return int(bad[0]), False
    bad = np.flatnonzero(np.any((c < 0) | (c > 1), axis=1))
    return (int(bad[0]), True) if bad.size else None



def blend(item: np.ndarray, node: np.ndarray, weight: np.ndarray, colors: np.ndarray, count: int) -> np.ndarray:
    """(count, 3) colours sum_i w c_i / sum_i w over the pairs (item[k],
    node[k]) with weights weight[k]; zeros where an item's weights sum to 0."""
    total = np.bincount(item, weight, minlength=count)
    out = np.zeros((count, 3))
    for k in range(3):
        out[:, k] = np.bincount(item, weight * colors[node, k], minlength=count)
    ok = total > 0
    out[ok] /= total[ok, None]
    return np.clip(out, 0.0, 1.0)


def blend_at_points(points: np.ndarray, centers: np.ndarray, radii: np.ndarray, colors: np.ndarray,
                    batch: int = 20_000) -> np.ndarray:
    """Colours at points from the nodes (centres, radii, colours) drawn
    there.  A point no support covers (the polygonizer's extension over a
    gap, a cell wide) takes the blend of the supports grown to twice their
    radius, and failing that the colour of the node whose support is nearest
    relative to its radius."""
    from ..mesh.field import SupportIndex  # the field's own support search

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(points), 3))
    if len(points) == 0 or len(centers) == 0:
        return out
    todo = np.arange(len(points))
    for grow in (1.0, 2.0):
        index = SupportIndex(centers, radii * grow)
        left = []
        for s in range(0, len(todo), batch):
            ids = todo[s:s + batch]
            pi, ni = index.pairs(points[ids])
            d = points[ids][pi] - centers[ni]
            w = pou_weight(np.einsum("ij,ij->i", d, d) / (grow * radii[ni]) ** 2)
            out[ids] = blend(pi, ni, w, colors, len(ids))
            left.append(ids[np.bincount(pi, w, minlength=len(ids)) <= 0])
        todo = np.concatenate(left)
        if todo.size == 0:
            return out
    for s in range(0, len(todo), 256):  # rare: far outside every support
        ids = todo[s:s + 256]
        rel = np.linalg.norm(points[ids][:, None, :] - centers[None], axis=2) / radii[None]
        out[ids] = colors[np.argmin(rel, axis=1)]
    return out
