"""Closing gaps between supports (issue 19): on a coarse mesh the leaves sit
around the vertices, and a long triangle's interior can lie outside every
support (fertility, 4.5K vertices: 233 of its 302 pinhole pixels over the
14 views at 256^2 were rays through such a face, at support weight 0), so
the rendered surface has a pinhole there although every vertex is fitted.

The mesh's own faces say where the surface is: each face is sampled
(face_samples, about GAP_SPACING x the supports at its corners apart); a
sample that no leaf holding it (within GAP_RHO of its radius) draws a
front-facing surface near (reproduced) is a gap, and gets a small leaf
centred on it (selection.patch_centres' k-nearest supports, fitted on the
scan's points and checked on the data like every leaf), GAP_ROUNDS rounds
at most, GAP_BUDGET x the leaves per round at most, each sample tried
once.  Only faces are sampled, so an open scan's holes (no face) stay
open: no surface is invented over them.  Point clouds have no faces and
are left as they are.  It runs by default on closed meshes (closes_gaps;
FitOptions.close_mesh_gaps)."""

from __future__ import annotations

import time

import numpy as np

from ..model.polynomial import evaluate_jet, scale_factors
from .constants import (COVERAGE_FACTOR, GAP_BATCH, GAP_BUDGET, GAP_MAX_DIVISIONS, GAP_MIN_DIVISIONS, GAP_RHO,
                        GAP_ROUNDS, GAP_SPACING, GAP_THIN, MIN_SHRINK, SHRINK_MARGIN, SHRUNK_SEEDS)
from .coverage import coverage_seeds, uncovered_radius
from .octree import NodeTable
from .options import FitOptions, Progress
from .preparation import FitData
from .scan_distance import face_sag
from .selection import Choice, patch_centres
from .sphere_index import spheres_holding


def close_gaps(data: FitData, nodes: NodeTable, options: FitOptions, report: Progress,
               owner_of_point) -> NodeTable:
    """Add leaves where the leaves' surface does not reproduce the mesh's
    faces (reproduced).  owner_of_point(nodes) -> (N,) the leaf owning
    each point (the new leaves become its siblings)."""
    data.info["gap_leaves"] = 0
    if data.faces is None or len(data.faces) == 0:
        return nodes
    t0 = time.perf_counter()
    nodes = nodes.flat()
    leaf = np.flatnonzero(nodes.leaf[0].astype(bool))
    centers, radii, coeffs = nodes.centers[0][leaf], nodes.radii[0][leaf], nodes.coeffs[0][leaf]
    samples, fid = face_samples(data, centers, radii)
    sag = face_sag(data.points, data.normals, data.faces, data.boundary_vertices(), data.tol)
    gap = ~reproduced(data, samples, fid, centers, radii, coeffs, sag)
    samples, fid = samples[gap], fid[gap]
    lo_id = np.arange(len(samples))
    tried = np.zeros(len(samples), dtype=bool)
    left = np.ones(len(samples), dtype=bool)
    added = tried_leaves = 0
    budget = max(1, int(GAP_BUDGET * len(leaf)))
    for round_ in range(GAP_ROUNDS):
        if len(samples) == 0:
            break
        report(0.975 + 0.005 * round_, f"closing {len(samples)} gaps between the leaves on the mesh's faces")
        picked = _thin(samples, GAP_THIN * float(np.median(radii)))
        if len(picked) > budget:  # evenly over the gaps; the next round sees the rest
            picked = picked[np.linspace(0, len(picked) - 1, budget).astype(np.int64)]
        tried_leaves += len(picked)
        c, r, ch = patch_centres(data, options, samples[picked])
        # A sample is tried once: where its leaf does not draw the face
        # either (a small fallback fit off it), a second leaf there would not.
        tried[lo_id[picked]] = True
        # A leaf whose zero set leaves the data (coverage.py; at a hole's rim
        # its support reaches past it) is shrunk to just inside its first
        # miss (the surface inside does not move, its centre stays held)
        # and re-checked with denser seeds; one that still misses is dropped.
        bad = np.flatnonzero(ch.cover < 1.0)
        if bad.size:
            factor = np.maximum(ch.cover[bad] * SHRINK_MARGIN, MIN_SHRINK)
            r[bad] *= factor
            ch.coeff[bad] *= scale_factors(factor) / factor[:, None]
            ch.cover[bad] = uncovered_radius(data, c[bad], r[bad], ch.coeff[bad], coverage_seeds(SHRUNK_SEEDS))
        # A fit that failed (no point in its support, a degenerate one) has
        # no surface: not a leaf.
        good = ch.within & (ch.cover >= 1.0)
        c, r = c[good], r[good]
        ch = Choice(*(getattr(ch, name)[good] for name in Choice.__dataclass_fields__))
        if len(c):
            _, vertex = data.index.nearest(c)
            owner = owner_of_point(nodes)[vertex]
            nodes.add(centers=c, radii=r, degrees=ch.degree, coeffs=ch.coeff, errors=ch.err, rms=ch.rms,
                      flips=ch.flips, counts=ch.counts, parents=nodes.parents[0][owner],
                      leaf=np.ones(len(c), bool), cover=ch.cover, level=nodes.level[0][owner] + 1,
                      first_point=np.zeros(len(c), np.int64), last_point=np.zeros(len(c), np.int64))
            nodes = nodes.flat()
            added += len(c)
        gap = ~reproduced(data, samples, fid, c, r, ch.coeff, sag)
        left[lo_id[~gap]] = False
        keep = gap & ~tried[lo_id]
        samples, fid, lo_id = samples[keep], fid[keep], lo_id[keep]
    data.info["gap_leaves"] = added
    data.info["gap_candidates"] = tried_leaves
    data.info["gaps_left"] = int(left.sum())
    data.info["gap_seconds"] = round(time.perf_counter() - t0, 3)
    return nodes


def closes_gaps(data: FitData, options: FitOptions) -> bool:
    """Whether the fit closes gaps on the mesh's faces: close_mesh_gaps, or
    where it is None, a mesh without holes or borders (every edge shared
    by two faces)."""
    if data.faces is None or len(data.faces) == 0:
        return False
    if options.close_mesh_gaps is None:
        return data.boundary_vertices().size == 0
    return bool(options.close_mesh_gaps)


def face_samples(data: FitData, centers, radii) -> tuple[np.ndarray, np.ndarray]:
    """Points inside the mesh's faces: each face cut into n^2 similar
    triangles, n = its longest edge / (GAP_SPACING x the smallest support
    holding its corners), at most GAP_MAX_DIVISIONS, and their centroids
    taken.  Returns (samples (S, 3), their face ids (S,))."""
    pts, faces = data.points, data.faces
    local = _vertex_support(pts, centers, radii)[faces].min(axis=1)
    local = np.where(local > 0, local, float(np.median(radii)))
    corner = pts[faces]  # (F, 3, 3)
    longest = np.max(np.linalg.norm(corner - np.roll(corner, 1, axis=1), axis=2), axis=1)
    div = np.clip(np.ceil(longest / (GAP_SPACING * local)), 1, GAP_MAX_DIVISIONS).astype(np.int64)
    out, fid = [np.zeros((0, 3))], [np.zeros(0, np.int64)]
    for n in np.unique(div[div >= GAP_MIN_DIVISIONS]):
        sel = np.flatnonzero(div == n)
        w = _centroid_weights(int(n))
        out.append(np.einsum("lk,fkd->fld", w, corner[sel]).reshape(-1, 3))
        fid.append(np.repeat(sel, len(w)))
    return np.concatenate(out), np.concatenate(fid)


def reproduced(data: FitData, x, fid, centers, radii, coeffs, sag) -> np.ndarray:
    """(S,) bool: some leaf holding the face sample x within GAP_RHO of its
    radius draws its surface within the allowance of it (COVERAGE_FACTOR
    tolerances plus the face's sag, `sag` = scan_distance.face_sag per face;
    first-order distance |g| / |grad g|), facing the way the face does (the
    ray caster culls back faces of an oriented model)."""
    out = np.zeros(len(x), dtype=bool)
    if len(x) == 0 or len(centers) == 0:
        return out
    normal = data.normals[data.faces].sum(axis=1)
    held = radii * GAP_RHO
    for lo in range(0, len(x), GAP_BATCH):
        sl = slice(lo, lo + GAP_BATCH)
        pid, sph = spheres_holding(x[sl], centers, held)
        if pid.size == 0:
            continue
        u = (x[sl][pid] - centers[sph]) / radii[sph, None]
        jet = evaluate_jet(coeffs[sph], u)
        gn = np.sqrt(jet.gradient_norm2)
        f = fid[sl][pid]
        near = np.abs(jet.value) * radii[sph] <= (COVERAGE_FACTOR * data.tol + sag[f]) * gn
        if data.oriented:
            near &= np.einsum("ij,ij->i", jet.gradient, normal[f]) > 0
        out[lo + pid[near]] = True
    return out


def _centroid_weights(n: int) -> np.ndarray:
    """Barycentric weights (n^2, 3) of the centroids of a triangle's n^2
    similar sub-triangles."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = (i + j) <= n - 1
    down = (i + j) <= n - 2
    a = np.concatenate([i[up] + 1 / 3, i[down] + 2 / 3])
    b = np.concatenate([j[up] + 1 / 3, j[down] + 2 / 3])
    return np.stack([a, b, n - a - b], axis=1) / n


def _vertex_support(pts, centers, radii) -> np.ndarray:
    """Per point: the largest radius of the leaves holding it (0 if none)."""
    pid, sph = spheres_holding(pts, centers, radii)
    out = np.zeros(len(pts))
    if pid.size:
        np.maximum.at(out, pid, radii[sph])
    return out


def _thin(points, cell: float) -> np.ndarray:
    """Indices of one point per grid cell of size `cell` (the first in input order)."""
    key = np.floor((points - points.min(axis=0)) / max(cell, 1e-300)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)
