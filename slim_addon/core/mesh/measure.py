"""Measures of a polygonized mesh: its edges, topology (watertight,
manifold, winding, Euler number, components) and the distance of points to
the zero set it approximates."""

from __future__ import annotations

import numpy as np

from .field import ZERO_SET_TOLERANCE, SlimField
from ..model.projection import newton_project

EDGE_KEY = np.int64(1) << 31  # edge key = lower vertex id * this + higher id
# zero_set_distance along the gradient: at most this many Newton steps from
# each point, certified by field.ZERO_SET_TOLERANCE and polished, so the
# path length is the distance to round-off, not to the tolerance.
PATH_STEPS = 4


def mesh_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (E, 2) (sorted pairs) and (F, 3) the edge id of each
    face's edges e0 = v0v1, e1 = v1v2, e2 = v2v0."""
    a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    keys, inverse = np.unique(np.minimum(a, b) * EDGE_KEY + np.maximum(a, b), return_inverse=True)
    return np.stack([keys // EDGE_KEY, keys % EDGE_KEY], axis=1), inverse.reshape(-1, 3)


def mesh_topology(faces: np.ndarray, n_vertices: int) -> dict:
    """Watertightness and manifoldness of a triangle mesh, without trimesh:
    every edge in exactly two faces (watertight), used once in each
    direction (winding consistent); Euler number and component count."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return {"watertight": False, "winding_consistent": True, "boundary_edges": 0,
                "nonmanifold_edges": 0, "euler_number": 0, "components": 0, "degenerate_faces": 0}
    a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    keys, inverse, counts = np.unique(np.minimum(a, b) * EDGE_KEY + np.maximum(a, b),
                                      return_inverse=True, return_counts=True)
    edges = np.stack([keys // EDGE_KEY, keys % EDGE_KEY], axis=1)
    forward = a < b
    n_forward = np.bincount(inverse.ravel(), forward, minlength=len(edges))
    two = counts == 2
    used = np.unique(faces)
    return {
        "watertight": bool(np.all(two)),
        "winding_consistent": bool(np.all(n_forward[two] == 1)),
        "boundary_edges": int(np.sum(counts == 1)),
        "nonmanifold_edges": int(np.sum(counts > 2)),
        "euler_number": int(len(used) - len(edges) + len(faces)),
        "components": _component_count(edges, used),
        "degenerate_faces": int(np.sum((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
                                       | (faces[:, 2] == faces[:, 0]))),
    }


def _component_count(edges: np.ndarray, used: np.ndarray) -> int:
    parent = component_labels(edges, int(used.max()) + 1 if used.size else 0)
    return int(len(np.unique(parent[used])))


def component_labels(edges: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected components by vectorized hooking and pointer jumping: the
    smallest vertex id of each vertex's component."""
    parent = np.arange(n_vertices)
    a, b = edges[:, 0], edges[:, 1]
    while True:
        pa, pb = parent[a], parent[b]
        if np.all(pa == pb):
            break
        np.minimum.at(parent, np.maximum(pa, pb), np.minimum(pa, pb))
        while True:  # compress to the roots
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt
    return parent


def zero_set_distance(fld: SlimField, points: np.ndarray, along_gradient: bool = False,
                      reach: float = 0.0) -> np.ndarray:
    """Distance of points to the zero set of f: first-order |f| / |grad f|, or
    (along_gradient) the length of the Newton path x -> f = 0 along the
    gradient (NaN where it leaves the supports or does not converge).
    reach > 0: of f extended that far past the supports (the polygonizer's
    mesh.stats["extension_reach"]; SlimField.evaluate_extended)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not along_gradient:
        s = fld.evaluate_extended(points, reach, with_gradient=True)
        gn = np.linalg.norm(s.gradient, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.abs(s.value) / gn

    def jet(x, rows):
        s = fld.evaluate_extended(x, reach, with_gradient=True)
        return s.value, s.gradient, None

    x, converged = newton_project(jet, points, tolerance=ZERO_SET_TOLERANCE * float(np.mean(fld.radii)),
                                  steps=PATH_STEPS, polish=True)
    return np.where(converged, np.linalg.norm(x - points, axis=1), np.nan)
