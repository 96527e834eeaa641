"""Polygonize a SLIM: a sparse, surface-projected, watertight triangle mesh.

Method (docs/POLYGONIZE.md has the why):

1. Seeds: every drawn node's centre is projected onto its own zero set, then
   onto the global function f (field.py); the lattice cells holding the
   seeds start a flood fill.
2. Flood fill over a cube lattice of edge h, in waves: a cell is active when
   f changes sign among its covered corners; the 26 neighbours of active
   cells are visited next. Only cells near the surface are ever evaluated
   (hashed cell keys, never a dense grid), and only surface components that
   a seed reaches are extracted (stray sheets of single nodes are not).
3. Lattice points closer than TAU h to the zero set are nudged away from it
   along the gradient (by at most TAU h, far too little to invert a
   tetrahedron), so no surface vertex can sit on a lattice point: this is
   what rules out duplicate vertices and zero-area triangles.
4. Marching tetrahedra on the Kuhn split of every active cell (six
   tetrahedra around the main diagonal; neighbouring cells share their face
   diagonals, so the split is conforming). One vertex per lattice edge with
   a sign change, deduplicated by a hashed edge key, so the mesh is
   watertight and manifold wherever the surface is closed.
5. Each vertex is moved onto the zero set by safeguarded Newton steps on f
   restricted to its lattice edge (bracketed, so it stays strictly inside
   its edge and the mesh stays embedded). Normals are grad f / |grad f|.
   Outside all supports f is undefined. Within EXTEND_CELLS lattice cells
   of a support it is extended by a Shepard blend of the nearby nodes' own
   distances (SlimField.evaluate_extended, continuous with f), so the thin
   gaps of a fitted scan's support shell get real values and vertices.
   Farther out lattice points only get the side of the nearest support
   (SlimField.sign_beyond), a vertex is only placed where the (extended) f
   is defined and zero, and tetrahedra whose sign change is only the end of
   the extension are left out, so an open surface ends in a boundary within
   a cell of its supports instead of closing up along them.
6. adaptive=True: edges whose midpoint lies farther than `tolerance` from
   the zero set are split and their midpoints Newton-projected along the
   gradient (conforming 1-, 2- and 3-edge splits, so watertightness holds),
   for a few rounds.

The lattice and its case tables (steps 2-4, TAU, EXTEND_CELLS) are in
lattice.py; the mesh measures (mesh_topology, zero_set_distance) in
measure.py, re-exported here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field

import numpy as np

from ..defaults import MESH_RESOLUTION
from ..errors import SlimCancelled, SlimInputError
from .field import ZERO_SET_TOLERANCE, SlimField
from .lattice import QUAD_TABLE, TET_CORNERS, TET_EDGES, TRI_TABLE, Lattice
from .measure import EDGE_KEY, component_labels, mesh_edges, mesh_topology, zero_set_distance
from ..model import SlimModel
from ..model.projection import newton_project, project_local

MAX_LATTICE_POINTS = 20_000_000
# Lattice points per (sum of the leaves' support discs pi r^2 / h^2): 0.4 to
# 3.6 measured (exact ellipsoid, fitted bunny, plane patches, rippled torus);
# a quarter of the smallest refuses a resolution up front only when the
# flood fill would certainly exceed max_lattice_points (it would otherwise
# crawl there wave by wave, for hours at an absurd resolution).
LATTICE_ESTIMATE = 0.1
EDGE_STEPS = 48  # Newton converges in a few; bisection needs up to ~45 near the supports' end
REFINE_ROUNDS = 4
# Seeds: the node-local Newton from each centre only starts the field
# projection (which certifies), so it stops at the same relative tolerance
# and its end points count wherever they lie in the inner 0.9 of the support.
SEED_TOLERANCE = 1e-9
SEED_STEPS = 8
SEED_SUPPORT = 0.9

__all__ = ["PolygonMesh", "cell_size_for", "mesh_edges", "mesh_topology", "polygonize", "project_to_zero_set",
           "zero_set_distance"]


@dataclass
class PolygonMesh:
    vertices: np.ndarray  # (V, 3) float64, on the zero set
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside (f > 0)
    normals: np.ndarray  # (V, 3) float64, unit grad f
    cell_size: float
    stats: dict = dc_field(default_factory=dict)

    def topology(self) -> dict:
        return mesh_topology(self.faces, len(self.vertices))


# ---------------------------------------------------------------- public API
def cell_size_for(model_or_field, resolution: float | None = None, relative: bool = False) -> float:
    """The lattice edge: `resolution` in model units, or with relative=True a
    fraction of the bounding-box diagonal of the drawn supports (default
    MESH_RESOLUTION of the diagonal)."""
    fld = _as_field(model_or_field)
    lo, hi = fld.bounds()
    diag = float(np.linalg.norm(hi - lo))
    if resolution is None:
        return diag * MESH_RESOLUTION
    try:
        res = float(resolution)
    except (TypeError, ValueError):
        raise SlimInputError(f"resolution must be a number, got {resolution!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise SlimInputError(f"resolution must be a finite number > 0, got {resolution!r}")
    if relative:
        if res >= 1:
            raise SlimInputError(f"a relative resolution is a fraction of the diagonal and must be < 1, got {res}")
        return diag * res
    return res


def polygonize(model_or_field, resolution: float | None = None, *, relative: bool = False,
               adaptive: bool = False, tolerance: float | None = None, progress=None,
               max_lattice_points: int = MAX_LATTICE_POINTS) -> PolygonMesh:
    """Mesh the zero set of a SLIM (an oriented SlimModel, an unoriented one,
    which is oriented first with orient.orient_model, or a SlimField).

    progress(fraction, message) is called now and then; it cancels the job by
    raising SlimCancelled or by returning False.
    adaptive: split edges whose midpoint is farther than `tolerance` (model
    units; default h / 100) from the zero set.
    """
    t0 = time.perf_counter()
    report = _progress_reporter(progress)
    report(0.0, "preparing the field")
    fld = _as_field(model_or_field, report)
    h = cell_size_for(fld, resolution, relative)
    _check_lattice_budget(fld, h, max_lattice_points)
    lattice = Lattice(fld, h, max_lattice_points)
    report(0.02, "seeding")
    seeds = _seed_cells(fld, lattice)
    if seeds.size == 0:
        raise SlimInputError("no point of the zero set was found inside the node supports: nothing to polygonize")
    active, waves = _flood_fill(lattice, seeds, report)
    report(0.6, f"triangulating {len(active)} cells")
    vertices, normals, faces = _triangulate(fld, lattice, active, report)
    vertices, normals, faces, dropped = _drop_extension_only_components(fld, vertices, normals, faces)
    if len(faces) == 0:
        raise SlimInputError("the zero set crosses no lattice cell at this resolution: try a finer one")
    stats = {"lattice_points": int(len(lattice.keys)), "active_cells": int(len(active)), "waves": waves,
             "seed_cells": int(len(seeds)), "uncovered_lattice_points": int(np.sum(~np.isfinite(lattice.val))),
             "dropped_extension_components": dropped}
    if adaptive:
        tol = h / 100 if tolerance is None else float(tolerance)
        if not (math.isfinite(tol) and tol > 0):
            raise SlimInputError(f"tolerance must be a finite number > 0, got {tolerance!r}")
        vertices, normals, faces, rounds = _refine(fld, vertices, normals, faces, tol, h / 64, report)
        stats.update(refine_rounds=rounds, tolerance=tol)
    stats["extension_reach"] = lattice.reach
    stats["extended_vertices"] = int(np.sum(~fld.evaluate(vertices).covered))
    stats["seconds"] = time.perf_counter() - t0
    report(1.0, f"{len(faces)} faces")
    return PolygonMesh(vertices, faces, normals, h, stats)


def _check_lattice_budget(fld: SlimField, h: float, max_points: int) -> None:
    estimate = LATTICE_ESTIMATE * float(np.sum(np.pi * fld.radii ** 2)) / (h * h)
    if estimate > max_points:
        raise SlimInputError(f"resolution {h:g} needs about {estimate:.3g} lattice points or more, over the "
                             f"limit of {max_points}: use a coarser resolution")


def _as_field(model_or_field, report=None) -> SlimField:
    if isinstance(model_or_field, SlimField):
        return model_or_field
    if not isinstance(model_or_field, SlimModel):
        raise SlimInputError(f"expected a SlimModel or SlimField, got {type(model_or_field).__name__}")
    model = model_or_field
    if model.node_count == 0:
        raise SlimInputError("the model has no nodes: there is no surface to polygonize")
    model.validate()
    if not model.oriented:
        from .orient import orient_model

        if report is not None:
            report(0.01, "orienting node signs")
        model = orient_model(model)
    return SlimField(model)


def _progress_reporter(progress):
    def report(fraction: float, message: str) -> None:
        if progress is not None and progress(float(fraction), message) is False:
            raise SlimCancelled("polygonization cancelled")
    return report


# ---------------------------------------------------------------- seeds and flood fill
def _seed_cells(fld: SlimField, lattice: Lattice) -> np.ndarray:
    """Cells holding the projections of the node centres onto f = 0."""
    # Newton on each node's own polynomial, from its centre; only a start
    # for the field projection below, so unconverged rows inside count too.
    u, _ = project_local(fld.coeffs, np.zeros((len(fld.centers), 3)), tolerance=SEED_TOLERANCE,
                         steps=SEED_STEPS)
    inside = np.einsum("ij,ij->i", u, u) < SEED_SUPPORT ** 2
    x = fld.centers[inside] + fld.radii[inside, None] * u[inside]
    x, ok = project_to_zero_set(fld, x, steps=6, max_step=0.5 * fld.radii[inside])
    x = x[ok]
    return np.unique(lattice.key_of(x)) if len(x) else np.zeros(0, np.int64)


def project_to_zero_set(fld: SlimField, x: np.ndarray, steps: int = 6, max_step=None):
    """Newton steps along the gradient of f, x <- x - f grad f / |grad f|^2
    (each at most max_step long); returns (points, converged), converged =
    covered and |f| / |grad f| <= field.ZERO_SET_TOLERANCE x the mean support radius."""

    def jet(points, rows):
        s = fld.evaluate(points, with_gradient=True)
        return s.value, np.nan_to_num(s.gradient), s.covered

    return newton_project(jet, x, tolerance=ZERO_SET_TOLERANCE * float(np.mean(fld.radii)), steps=steps,
                          max_step=max_step)


def _flood_fill(lattice: Lattice, seeds: np.ndarray, report) -> tuple[np.ndarray, int]:
    """All active cells reachable from the seed cells through 26-neighbours."""
    frontier = np.unique((seeds[:, None] + lattice.neighbour_offsets[None, :]).ravel())
    visited = frontier
    active_parts = []
    waves = 0
    while frontier.size:
        waves += 1
        corners = frontier[:, None] + lattice.corner_offsets[None, :]
        lattice.ensure(corners.ravel())
        signs = lattice.sign[lattice.lookup(corners)]
        active = frontier[(signs < 0).any(axis=1) & (signs > 0).any(axis=1)]
        active_parts.append(active)
        nxt = np.unique((active[:, None] + lattice.neighbour_offsets[None, :]).ravel())
        frontier = nxt[~_contains(visited, nxt)]
        visited = np.union1d(visited, frontier)
        n_active = sum(len(a) for a in active_parts)
        # The share of the surface still ahead is unknown; this only moves forward.
        report(0.05 + 0.55 * (1 - 1 / (1 + 0.1 * waves)), f"wave {waves}: {n_active} active cells")
    return np.sort(np.concatenate(active_parts)), waves


def _contains(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    if sorted_keys.size == 0:
        return np.zeros(len(keys), dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[pos] == keys


# ---------------------------------------------------------------- marching tetrahedra
def _triangulate(fld: SlimField, lattice: Lattice, active: np.ndarray, report):
    corner_keys = active[:, None] + lattice.corner_offsets[None, :]  # (A, 8)
    corner_idx = lattice.lookup(corner_keys)
    tet_idx = corner_idx[:, TET_CORNERS].reshape(-1, 4)  # (A * 6, 4) lattice point ids
    tet_keys = corner_keys[:, TET_CORNERS].reshape(-1, 4)
    tet_code = np.broadcast_to(TET_CORNERS[None], (len(active), 6, 4)).reshape(-1, 4)
    signs = lattice.sign[tet_idx]
    usable = np.all(signs != 0, axis=1)
    code = ((signs < 0) * (1 << np.arange(4))).sum(axis=1)
    keep = usable & (code > 0) & (code < 15)
    tet_idx, tet_keys, tet_code, code, signs = tet_idx[keep], tet_keys[keep], tet_code[keep], code[keep], signs[keep]

    # Every Kuhn edge joins corner codes whose bits nest (one end = the other
    # + a 0/1 offset): key = lattice key of the lower end * 8 + offset bits.
    ea, eb = TET_EDGES[:, 0], TET_EDGES[:, 1]
    edge_keys = np.minimum(tet_keys[:, ea], tet_keys[:, eb]) * 8 + (tet_code[:, eb] ^ tet_code[:, ea])  # (T, 6)
    crossing = signs[:, ea] != signs[:, eb]
    unique_edges, first = np.unique(edge_keys[crossing], return_index=True)
    ends_a = tet_idx[:, ea][crossing][first]
    ends_b = tet_idx[:, eb][crossing][first]
    report(0.7, f"projecting {len(unique_edges)} vertices onto the zero set")
    vertices, normals, found = _edge_roots(fld, lattice.pos[ends_a], lattice.val[ends_a], lattice.sign[ends_a],
                                           lattice.pos[ends_b], lattice.val[ends_b], lattice.h, lattice.reach)
    vid = np.full(edge_keys.shape, -1, dtype=np.int64)
    vid[crossing] = np.searchsorted(unique_edges, edge_keys[crossing])
    # An edge into the uncovered region whose covered part has no zero (the
    # sign change is only at the end of the supports) gives no vertex: its
    # tetrahedra are left out, so the mesh gets a boundary there, never a
    # wall along the support boundary.
    lost = ~found[np.maximum(vid, 0)] & (vid >= 0)
    whole = ~lost.any(axis=1)
    vid, code = vid[whole], code[whole]

    rows = np.arange(len(code))
    single = TRI_TABLE[code, 0] >= 0
    tri = vid[rows[single, None], TRI_TABLE[code[single]]]
    q = vid[rows[~single, None], QUAD_TABLE[code[~single]]]  # cycle (ac, ad, bd, bc)
    # Split each quad along its shorter diagonal (quads never leave their tet).
    d_ac_bd = np.linalg.norm(vertices[q[:, 0]] - vertices[q[:, 2]], axis=1)
    d_ad_bc = np.linalg.norm(vertices[q[:, 1]] - vertices[q[:, 3]], axis=1)
    first_diag = (d_ac_bd <= d_ad_bc)[:, None]
    t1 = np.where(first_diag, q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    t2 = np.where(first_diag, q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    faces = np.concatenate([tri, t1, t2])
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], normals[used], remap[faces]


def _edge_roots(fld: SlimField, pa, fa, sa, pb, fb, h: float, reach: float):
    """Zero of f on segments pa-pb whose ends have opposite signs (sa at pa;
    fa or fb may be NaN: that end lies outside all supports). Newton on the
    segment parameter, kept inside the shrinking sign bracket, bisection when
    a step leaves it or lands outside the supports (which counts as the
    uncovered end's side). Returns (points, unit normals, found)."""
    n = len(pa)
    lo, hi = np.zeros(n), np.ones(n)
    both = np.isfinite(fa) & np.isfinite(fb)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(both, np.clip(fa / (fa - fb), 0.05, 0.95), 0.5)
    x = pa + t[:, None] * (pb - pa)
    grad = np.zeros((n, 3))
    found = np.zeros(n, dtype=bool)
    lo_negative = sa < 0
    nan_side_lo = ~np.isfinite(fa)  # outside the supports counts as this end's side
    live = np.arange(n)
    tol = 1e-10 * h
    for _ in range(EDGE_STEPS):
        if live.size == 0:
            break
        seg = pb[live] - pa[live]
        xs = pa[live] + t[live, None] * seg
        s = fld.evaluate_extended(xs, reach, with_gradient=True)
        f, g = s.value, s.gradient
        finite = np.isfinite(f)
        gn = np.linalg.norm(np.where(finite[:, None], g, 0.0), axis=1)
        done = finite & (np.abs(f) <= tol * gn)
        x[live[finite]] = xs[finite]
        grad[live[finite]] = g[finite]
        found[live[done]] = True
        at_lo_side = np.where(finite, (f < 0) == lo_negative[live], nan_side_lo[live])
        lo[live] = np.where(at_lo_side, t[live], lo[live])
        hi[live] = np.where(at_lo_side, hi[live], t[live])
        slope = np.einsum("ij,ij->i", np.where(finite[:, None], g, 0.0), seg)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_new = t[live] - f / slope
        inside = finite & np.isfinite(t_new) & (t_new > lo[live]) & (t_new < hi[live])
        # A Newton step this short lands within ~(step)^2 of the zero set:
        # take it without another evaluation (the normal moves by ~1e-6 h).
        final = ~done & inside & (np.abs(t_new - t[live]) * np.linalg.norm(seg, axis=1) < 1e-6 * h)
        x[live[final]] = pa[live[final]] + t_new[final, None] * seg[final]
        found[live[final]] = True
        done |= final
        t[live] = np.where(inside, t_new, 0.5 * (lo[live] + hi[live]))
        live = live[~done & (hi[live] - lo[live] > 1e-13)]
    return x, _unit_rows(grad), found


def _drop_extension_only_components(fld: SlimField, vertices, normals, faces):
    """Leave out connected pieces with no vertex where f itself is defined:
    they lie wholly on the extension past the supports (tiny bubbles where
    continued polynomials cross zero in a gap), a surface the data never had."""
    if len(faces) == 0:
        return vertices, normals, faces, 0
    edges, _ = mesh_edges(faces)
    label = component_labels(edges, len(vertices))
    real = np.zeros(len(vertices), dtype=bool)
    real[np.unique(label[fld.evaluate(vertices).covered])] = True
    keep = real[label[faces[:, 0]]]
    dropped = int(len(np.unique(label[faces[~keep, 0]])))
    if dropped == 0:
        return vertices, normals, faces, 0
    faces = faces[keep]
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], normals[used], remap[faces], dropped


def _unit_rows(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


# ---------------------------------------------------------------- adaptive refinement
def refine_mesh(fld: SlimField, V, N, F, tol: float, min_length: float, report):
    """Split the edges whose midpoint is farther than tol from the zero set
    (adaptive=True; render_mesh's last step). Returns (V, N, F, rounds)."""
    return _refine(fld, V, N, F, tol, min_length, report)


def _refine(fld: SlimField, V, N, F, tol: float, min_length: float, report):
    rounds = 0
    settled = np.zeros(0, np.int64)  # keys of edges already known to need no split
    for rounds in range(1, REFINE_ROUNDS + 1):
        edges, face_edges = mesh_edges(F)
        keys = edges[:, 0] * EDGE_KEY + edges[:, 1]
        todo = np.flatnonzero(~_contains(settled, keys))  # only edges made last round
        a, b = V[edges[todo, 0]], V[edges[todo, 1]]
        length = np.linalg.norm(b - a, axis=1)
        mid = 0.5 * (a + b)
        s = fld.evaluate(mid, with_gradient=True)
        gn = np.linalg.norm(np.nan_to_num(s.gradient), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            err = np.abs(s.value) / gn
        split = s.covered & (gn > 0) & (err > tol) & (length > min_length)
        idx = np.flatnonzero(split)
        x, ok = project_to_zero_set(fld, mid[idx], steps=6, max_step=0.25 * length[idx])
        ok &= np.linalg.norm(x - mid[idx], axis=1) < 0.5 * length[idx]
        # Within tolerance, or not safely splittable: never looked at again.
        settled = np.union1d(settled, np.concatenate([keys[todo[~split]], keys[todo[idx[~ok]]]]))
        idx, x = idx[ok], x[ok]
        if idx.size == 0:
            rounds -= 1
            break
        new_id = np.full(len(edges), -1, dtype=np.int64)
        new_id[todo[idx]] = len(V) + np.arange(len(idx))
        V = np.concatenate([V, x])
        N = np.concatenate([N, _unit_rows(np.nan_to_num(fld.evaluate(x, with_gradient=True).gradient))])
        F = _split_faces(V, F, new_id[face_edges])
        report(0.9 + 0.02 * rounds, f"refinement round {rounds}: {len(F)} faces")
    return V, N, F, rounds


def _split_faces(V: np.ndarray, F: np.ndarray, mids: np.ndarray) -> np.ndarray:
    """Subdivide faces (v0, v1, v2) whose edges e0 = v0v1, e1 = v1v2, e2 = v2v0
    have new midpoints mids (F, 3) (-1: not split). Decisions are per edge, so
    both faces of an edge agree and the mesh stays conforming."""
    split = mids >= 0
    count = split.sum(axis=1)
    out = [F[count == 0]]
    # Rotate so that a lone split edge is e0 and a lone unsplit edge is e2.
    lone = np.where(count == 1, np.argmax(split, axis=1), (np.argmin(split, axis=1) + 1) % 3)
    rot = (np.arange(3)[None, :] + lone[:, None]) % 3
    v = np.take_along_axis(F, rot, axis=1)
    m = np.take_along_axis(mids, rot, axis=1)
    one, two, three = count == 1, count == 2, count == 3
    v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
    m0, m1, m2 = m[:, 0], m[:, 1], m[:, 2]
    out += [np.stack([v0, m0, v2], 1)[one], np.stack([m0, v1, v2], 1)[one]]
    # Two splits (e0, e1): corner triangle at v1, then the quad v0 m0 m1 v2.
    diag_a = np.linalg.norm(V[m0] - V[v2], axis=1) <= np.linalg.norm(V[v0] - V[m1], axis=1)
    out.append(np.stack([m0, v1, m1], 1)[two])
    ta, tb = two & diag_a, two & ~diag_a
    out += [np.stack([v0, m0, v2], 1)[ta], np.stack([m0, m1, v2], 1)[ta],
            np.stack([v0, m0, m1], 1)[tb], np.stack([v0, m1, v2], 1)[tb]]
    c0, c1, c2 = F[three, 0], F[three, 1], F[three, 2]
    n0, n1, n2 = mids[three, 0], mids[three, 1], mids[three, 2]
    out += [np.stack([c0, n0, n2], 1), np.stack([c1, n1, n0], 1), np.stack([c2, n2, n1], 1),
            np.stack([n0, n1, n2], 1)]
    return np.concatenate(out).astype(np.int64)


