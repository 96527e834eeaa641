"""Render geometry for a SLIM object: a lean triangle mesh with a measured error.

    mesh = build_render_mesh(model, resolution=None, progress=None)
    mesh.vertices, mesh.faces, mesh.normals, mesh.cell_size, mesh.expected_error, mesh.seconds
    mesh.colors   (V, 3) linear RGB of a model with node colours, else None

`resolution` is the polygonizer's lattice cell as a fraction of the model's
diagonal (default defaults.RENDER_RESOLUTION, default_render_resolution).
The mesh is (docs/POLYGONIZE.md, "Lean render mesh"):

1. the sparse polygonizer's watertight mesh at that cell h (vertices on the
   zero set, normals from the field's gradient);
2. simplified by error-bounded edge collapse (simplify.py) to a tolerance
   of RENDER_TOLERANCE_CELLS x h, so flat parts get large triangles and
   curved ones keep small ones;
3. refined where an edge's midpoint still strays more than the tolerance
   (the polygonizer's refine_mesh: ear tips, blends within a cell);
4. measured: `expected_error` is the largest first-order distance
   |f| / |grad f| to the zero set (model units) over the vertices, every
   face's centroid and every edge's midpoint where a support covers the
   sample (the SLIM surface is defined), the same measure the collapses are
   held to, taken on the final mesh. Samples on the polygonizer's extension
   across gaps of the supports (a cell wide, at the rims of a scan's holes)
   are measured against the extension's zero set and reported apart
   (stats["extension_max_error"], ["extension_samples"]); stats also holds
   the 99th percentile and the phase timings.

A model with node colours (model.colors) gives every vertex the blend of
the leaves' colours with the field's partition-of-unity weights, the ones
its normals and the renderers use (core/model/colours.py).

The arrays are read-only, so a cache may hand one mesh to many objects.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field

import numpy as np

from ..defaults import RENDER_RESOLUTION
from ..errors import SlimCancelled, SlimInputError
from ..model import SlimModel
from ..lod.cut import error_cut
from ..model.colours import blend_at_points
from .field import SlimField
from .measure import mesh_edges
from .orient import orient_model
from .polygonize import cell_size_for, polygonize, refine_mesh
from .simplify import simplify

# The collapse tolerance in lattice cells. The polygonizer's own chord error
# is ~0.02 h at the 99th percentile (centroids, fitted bunny at 1/128), so
# 0.1 h lets the collapses remove three to six of every seven triangles while
# keeping the mesh within 1/1000 of the diagonal at the default resolution,
# the fit's own default tolerance (defaults.FIT_TOLERANCE).
RENDER_TOLERANCE_CELLS = 0.1
# Nodes whose fit error is at most this many cells stand in for their
# leaves while the mesh is made (a quarter of the collapse tolerance, so
# the mesh's error against the leaves stays within it; measured, not assumed).
CUT_ERROR_CELLS = 0.025
# ... and whose supports are at most this many cells across: the polygonizer
# seeds its lattice from node centres near the surface, which a large exact
# node (a sphere's one quadric, centred inside it) does not give.
CUT_RADIUS_CELLS = 2.0

__all__ = ["RENDER_TOLERANCE_CELLS", "RenderMesh", "build_render_mesh", "default_render_resolution",
           "measure_error"]


@dataclass(frozen=True)
class RenderMesh:
    vertices: np.ndarray  # (V, 3) float64, model space, on the zero set
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside (f > 0)
    normals: np.ndarray  # (V, 3) float64, unit gradient of the field
    cell_size: float  # the polygonizer's lattice edge, model units
    expected_error: float  # model units: measured max distance of the mesh to the zero set
    seconds: float  # generation time, measurement included
    stats: dict = dc_field(default_factory=dict, compare=False)
    colors: np.ndarray | None = None  # (V, 3) float64 linear RGB, or None (the model has no colours)


def default_render_resolution(model) -> float:
    """The render resolution for `model`: a fraction of its diagonal, so the
    mesh scales with the model (defaults.RENDER_RESOLUTION)."""
    return RENDER_RESOLUTION


def build_render_mesh(model, resolution: float | None = None, *, lean: bool = True,
                      tolerance: float | None = None, progress=None) -> RenderMesh:
    """Polygonize, simplify (lean=True) and measure a SlimModel.

    resolution: the lattice cell as a fraction of the diagonal (0 < r < 1).
    tolerance: the collapse tolerance in model units (default
    RENDER_TOLERANCE_CELLS cells). progress(fraction, message) as
    polygonize's: it cancels by raising SlimCancelled or returning False.
    Raises SlimInputError for an empty or corrupt model, a bad resolution
    or tolerance, or a resolution too fine for memory."""
    t0 = time.perf_counter()
    if not isinstance(model, SlimModel):
        raise SlimInputError(f"expected a SlimModel, got {type(model).__name__}")
    if model.node_count == 0:
        raise SlimInputError("the model has no nodes: there is no surface to render")
    res = default_render_resolution(model) if resolution is None else resolution
    if not (_positive_number(res) and res < 1):
        raise SlimInputError(
            f"the render resolution is a fraction of the model's diagonal, a number in (0, 1); got {res!r}")
    if tolerance is not None and not _positive_number(tolerance):
        raise SlimInputError(f"tolerance must be a finite number > 0 (model units), got {tolerance!r}")
    model.validate()
    oriented = model if model.oriented else orient_model(model)
    leaves = SlimField(oriented)
    # The lattice cell is fixed: leaves far finer than it only cost time and
    # memory (a million-node model's first save took minutes and 10 GB), so
    # the mesh is made from the coarsest cut within CUT_ERROR_CELLS of a cell
    # and measured against the leaves below.
    # The cell is the leaves' (a fraction of their supports' diagonal), so
    # the cut changes the time, not the lattice.
    cell = cell_size_for(leaves, float(res), relative=True)
    cut = error_cut(oriented, CUT_ERROR_CELLS * cell, max_radius=CUT_RADIUS_CELLS * cell)
    fld = leaves if len(cut) == len(leaves.nodes) else SlimField(oriented, nodes=cut)
    mesh = polygonize(fld, cell, progress=_scaled(progress, 0.0, 0.5))
    h = float(mesh.cell_size)
    tol = RENDER_TOLERANCE_CELLS * h if tolerance is None else float(tolerance)
    reach = mesh.stats["extension_reach"]
    V, N, F = mesh.vertices, mesh.normals, mesh.faces
    stats = {"polygonized_faces": int(len(F)), "tolerance": float(tol), "resolution": float(res),
             "polygonize_seconds": float(mesh.stats["seconds"]), "field_nodes": int(len(fld.nodes)),
             "leaves": int(len(leaves.nodes))}
    t1 = time.perf_counter()
    if lean:
        V, N, F, s_stats = simplify(fld, V, N, F, float(tol), reach, report=_scaled(progress, 0.5, 0.9))
        stats.update(s_stats)
    # Where the field curves within a cell (ear tips, blends between nodes)
    # even the polygonizer's triangles stray up to ~0.8 h: split those edges.
    V, N, F, rounds = refine_mesh(fld, V, N, F, float(tol), h / 64, _scaled(progress, 0.9, 0.95))
    stats.update(refine_rounds=rounds, simplify_seconds=time.perf_counter() - t1)
    report = _scaled(progress, 0.95, 1.0)
    report(0.0, "measuring the render mesh's error")
    dist, covered = measure_error(leaves, V, F, reach)
    on_slim = dist[covered & np.isfinite(dist)]
    extended = dist[~covered & np.isfinite(dist)]
    expected = float(on_slim.max()) if on_slim.size else 0.0
    stats.update(p99_error=float(np.percentile(on_slim, 99)) if on_slim.size else 0.0,
                 extension_samples=int(extended.size),
                 extension_max_error=float(extended.max()) if extended.size else 0.0,
                 unmeasured_samples=int(np.sum(~np.isfinite(dist))), faces=int(len(F)), vertices=int(len(V)),
                 extension_reach=float(reach))
    colors = None
    if model.colors is not None:
        leaf = model.is_leaf
        colors = blend_at_points(V, model.centers[leaf], model.radii[leaf], model.colors[leaf])
    report(1.0, f"{len(F)} faces, error <= {expected:.3g}")
    for array in (V, F, N) + (() if colors is None else (colors,)):
        array.flags.writeable = False
    return RenderMesh(V, F, N, h, expected, time.perf_counter() - t0, stats, colors)


def measure_error(fld: SlimField, V: np.ndarray, F: np.ndarray, reach: float = 0.0):
    """Distances to the zero set of the mesh: at every vertex, face centroid
    and edge midpoint the first-order |f| / |grad f|, capped by the distance
    to the nearest corner of its face or edge plus that corner's own distance
    (the corners are on the zero set, so this bounds the distance outright
    where a small gradient inflates the first-order one); and per face the
    peak of the quadratic through its corners and edge midpoints, the chord
    error's leading term, where it lies inside the face. `covered`: a support
    covers the sample (else the distance is to the polygonizer's extension
    within `reach`, NaN beyond). Returns (distances, covered), one entry per
    vertex, face centroid, edge midpoint and face peak."""
    edges, face_edges = mesh_edges(F)
    centroid = V[F].mean(axis=1)
    points = np.concatenate([V, centroid, 0.5 * (V[edges[:, 0]] + V[edges[:, 1]])])
    s = fld.evaluate_extended(points, reach, with_gradient=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        signed = s.value / np.linalg.norm(s.gradient, axis=1)
    first = np.abs(signed)
    nv, nf = len(V), len(F)
    dv = np.nan_to_num(first[:nv], nan=np.inf)
    corner = np.linalg.norm(V[F] - centroid[:, None, :], axis=2) + dv[F]
    half = 0.5 * np.linalg.norm(V[edges[:, 1]] - V[edges[:, 0]], axis=1) + np.maximum(dv[edges[:, 0]],
                                                                                      dv[edges[:, 1]])
    cap = np.concatenate([np.full(nv, np.inf), corner.min(axis=1), half])
    dist = np.fmin(first, cap)
    peak = _quadratic_peak(signed[nv + nf:][face_edges])
    peak = np.fmin(peak, corner.min(axis=1))
    return np.concatenate([dist, peak]), np.concatenate([s.covered, s.covered[nv:nv + nf]])


def _quadratic_peak(mid: np.ndarray) -> np.ndarray:
    """Largest |e| inside each face of e(l) = 4 (m01 l0 l1 + m12 l1 l2 + m20 l2 l0),
    the quadratic that is 0 at the corners and m_ij (mid: (F, 3) signed, edges
    e0 = v0v1, e1 = v1v2, e2 = v2v0) at the edge midpoints; 0 where its
    stationary point lies outside the face (the peak is then on an edge, whose
    midpoint is sampled) or the quadratic is degenerate."""
    m01, m12, m20 = mid[:, 0], mid[:, 1], mid[:, 2]
    q = np.zeros((len(mid), 4, 4))
    q[:, 0, 1] = q[:, 1, 0] = 4 * m01
    q[:, 1, 2] = q[:, 2, 1] = 4 * m12
    q[:, 2, 0] = q[:, 0, 2] = 4 * m20
    q[:, :3, 3] = q[:, 3, :3] = 1.0  # grad e = mu (Lagrange), sum l = 1
    rhs = np.zeros((len(mid), 4))
    rhs[:, 3] = 1.0
    good = np.all(np.isfinite(mid), axis=1)
    good &= np.abs(np.linalg.det(np.where(good[:, None, None], q, np.eye(4)))) > 1e-12 * np.max(
        np.abs(np.nan_to_num(mid)), axis=1) ** 2
    out = np.zeros(len(mid))
    if good.any():
        lam = np.linalg.solve(q[good], rhs[good][..., None])[..., 0][:, :3]
        e = 4 * (m01[good] * lam[:, 0] * lam[:, 1] + m12[good] * lam[:, 1] * lam[:, 2]
                 + m20[good] * lam[:, 2] * lam[:, 0])
        out[good] = np.where(np.all(lam >= 0, axis=1), np.abs(e), 0.0)
    return out


def _positive_number(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))
            and math.isfinite(value) and value > 0)


def _scaled(progress, lo: float, hi: float):
    def report(fraction: float, message: str) -> None:
        if progress is not None and progress(lo + (hi - lo) * float(fraction), message) is False:
            raise SlimCancelled("render mesh cancelled")
    return report
