"""Per-node normal figures for the LOD cut's shading bound (issue 16).

A coarse node may stand in for its subtree only where its normals stay
close to those of the nodes it replaces.  For every node this module
samples its own surface at five points (its centre projected onto its zero
set, and that point moved by +-SAMPLE_OFFSET radii along two tangents, each
projected again with one Newton step), then computes bottom-up, level by
level, with whole-level numpy operations:

    deviation_i = max over children j of ( max over j's samples s of
                  angle(grad g_i(s), grad g_j(s)) + deviation_j ),   0 at leaves

an angle (degrees) that bounds, by the triangle inequality at the sampled
points, how far node i's normal turns from the leaf normals below it; and a
normal cone (unit axis, half-angle in degrees) holding the normals of the
node's samples and the cones of its children (axis angle plus child
half-angle), which the cut uses to bound depth error at grazing angles.
Samples of a child that fall outside the parent's support give the parent
180 degrees (it cannot stand in there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import SlimModel
from ..model.polynomial import coefficient_columns, evaluate_jet
from .hierarchy import FlatHierarchy, expand_ranges

# Tangent offset of the side samples, in support radii: supports overlap
# (~1.5x a patch's reach), and a pixel shows mostly the node whose centre
# is nearest, i.e. its core.  0.35 samples that core; 0.6 (the rim, where a
# neighbour is drawn too) gave the 98K torus parents of leaves ~5 degrees
# while its 128-px LOD frames had no pixel off by 2 (tests/test_lod.py).
SAMPLE_OFFSET = 0.35
SAMPLES = 5
_CHUNK = 200_000  # nodes per gather: (chunk * 5, 20) float64 rows, ~160 MB at most


@dataclass
class NodeShading:
    """Per node, bfs order (see module doc)."""

    deviation_deg: np.ndarray  # (N,) float64
    axis: np.ndarray  # (N, 3) float64 unit vectors
    cone_deg: np.ndarray  # (N,) float64 half-angle


def node_samples(coeffs: np.ndarray, centers: np.ndarray, radii: np.ndarray):
    """(points (n, 5, 3) model units, unit normals (n, 5, 3)) on each node's
    own surface (see module doc)."""
    g0, grad0 = coeffs[:, 0], coeffs[:, 1:4]
    norm2 = np.maximum(np.einsum("ij,ij->i", grad0, grad0), 1e-300)
    u0 = -(g0 / norm2)[:, None] * grad0
    n0 = grad0 / np.sqrt(norm2)[:, None]
    # No gradient at the centre (e.g. a sphere's quadric about its centre):
    # any frame will do, the Newton step below finds the surface.
    n0[np.einsum("ij,ij->i", n0, n0) < 0.5] = (0.0, 0.0, 1.0)
    helper = np.where(np.abs(n0[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n0, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n0, t1)
    offsets = np.stack([np.zeros_like(t1), t1, -t1, t2, -t2], axis=1) * SAMPLE_OFFSET
    u = u0[:, None, :] + offsets
    each = np.repeat(np.arange(len(coeffs)), SAMPLES)
    rows = [col[each] for col in coefficient_columns(coeffs)]  # only the columns in use
    flat_u = u.reshape(-1, 3)
    jet = evaluate_jet(rows, flat_u, order=1)
    grad = jet.gradient
    gn2 = np.maximum(np.einsum("ij,ij->i", grad, grad), 1e-300)
    flat_u = flat_u - (jet.value / gn2)[:, None] * grad  # one Newton step onto g = 0
    grad = evaluate_jet(rows, flat_u, order=1, with_value=False).gradient
    normals = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-300)
    points = centers[:, None, :] + radii[:, None, None] * flat_u.reshape(-1, SAMPLES, 3)
    return points, normals.reshape(-1, SAMPLES, 3)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between unit rows."""
    return np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)))


def node_shading(flat: FlatHierarchy, model: SlimModel) -> NodeShading:
    """The module doc's figures for every node of `flat` (bfs order)."""
    n = flat.node_count
    deviation = np.zeros(n)
    axis = np.zeros((n, 3))
    cone = np.zeros(n)
    if n == 0:
        return NodeShading(deviation, axis, cone)
    points = np.empty((n, SAMPLES, 3))
    normals = np.empty((n, SAMPLES, 3))
    for lo in range(0, n, _CHUNK):
        ids = flat.order[lo:lo + _CHUNK]
        points[lo:lo + _CHUNK], normals[lo:lo + _CHUNK] = node_samples(
            model.coeffs[ids], flat.centers[lo:lo + _CHUNK], flat.radii[lo:lo + _CHUNK])
    axis = normals.sum(axis=1)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
    cone = _angle(normals, axis[:, None, :]).max(axis=1)

    columns = coefficient_columns(model.coeffs)  # original ids, only the columns in use
    parent = np.full(n, -1, dtype=np.int64)
    inner = np.flatnonzero(flat.child_count > 0)
    parent[expand_ranges(flat.first_child[inner], flat.child_count[inner])] = np.repeat(inner, flat.child_count[inner])
    for k in range(flat.depth - 1, 0, -1):  # children's level, deepest first
        for lo in range(int(flat.level_start[k]), int(flat.level_start[k + 1]), _CHUNK):
            hi = min(lo + _CHUNK, int(flat.level_start[k + 1]))
            kids = np.arange(lo, hi)
            par = parent[kids]
            u = (points[kids] - flat.centers[par][:, None, :]) / flat.radii[par][:, None, None]
            each = np.repeat(flat.order[par], SAMPLES)
            rows = [col[each] for col in columns]
            grad = evaluate_jet(rows, u.reshape(-1, 3), order=1, with_value=False).gradient
            grad /= np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-300)
            turn = _angle(grad.reshape(-1, SAMPLES, 3), normals[kids])
            turn[np.linalg.norm(u, axis=2) > 1.0] = 180.0  # outside the parent's support
            dev = turn.max(axis=1) + deviation[kids]
            # Children are grouped by parent (bfs layout): one reduce per group.
            group = np.flatnonzero(np.r_[True, par[1:] != par[:-1]])
            heads = par[group]
            deviation[heads] = np.maximum(deviation[heads], np.maximum.reduceat(dev, group))
            reach = _angle(axis[kids], axis[par]) + cone[kids]
            cone[heads] = np.maximum(cone[heads], np.maximum.reduceat(reach, group))
    np.minimum(deviation, 180.0, out=deviation)
    # The node's own normals differ from the leaves' by up to its deviation.
    cone = np.minimum(cone + deviation, 180.0)
    return NodeShading(deviation, axis, cone)

