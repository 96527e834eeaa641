"""Repair after the octree: leaves that still draw surface where there is
no data (open boundaries, holes; for point clouds also sheets that leave
the slab of the points) are shrunk until they do not; leaves at a mesh's
holes and borders also have their zero set's rim curve sampled every
RIM_SPACING tolerances; points no leaf covers any more get patch leaves."""

from __future__ import annotations

import numpy as np

from ..model.polynomial import scale_factors
from .constants import (BOUNDARY_REACH, GROWTH, MIN_SHRINK, PATCH_RHO, REGROW_STEPS, RIM_RHO, SHRINK_MARGIN,
                        SHRINK_ROUNDS, SHRUNK_SEEDS)
from .coverage import coverage_seeds, uncovered_radius
from .octree import NodeTable
from .options import FitOptions, Progress
from .preparation import FitData
from .local_fit import fit_nodes
from .selection import choose_degrees, patch_nodes
from .spatial import SphereIndex


def repair_coverage(data: FitData, nodes: NodeTable, options: FitOptions, report: Progress,
                     order: np.ndarray) -> NodeTable:
    """Shrink every leaf that draws surface away from the data to the radius
    where its zero set is still covered (coefficients rescaled, so the
    surface inside does not move and |grad g| stays ~1); then count the
    points that no leaf covers any more."""
    nodes = nodes.flat()
    cover = nodes.cover[0]
    leaf = nodes.leaf[0].astype(bool)
    centers, radii, coeffs = nodes.centers[0], nodes.radii[0].astype(np.float64), nodes.coeffs[0]
    unchecked = np.flatnonzero(leaf & (cover < 0))
    if unchecked.size:
        report(0.86, f"checking {unchecked.size} leaves over tolerance for surface off the data")
        cover[unchecked] = uncovered_radius(data, centers[unchecked], radii[unchecked], coeffs[unchecked])
    # Leaves at a mesh's holes and borders draw their surface alone there
    # (no neighbour to blend with), so a miss of the sparse first samples
    # shows as it is: check their rim curves too (also after shrinking).
    rim = _leaves_at_mesh_boundary(data, centers, radii, leaf)
    at_rim = np.zeros(len(radii), dtype=bool)
    at_rim[rim] = True
    if rim.size:
        report(0.87, f"checking the rims of {rim.size} leaves at the mesh's borders")
        ids = _rim_can_lower(rim, cover)
        own = (nodes.first_point[0][ids], nodes.last_point[0][ids], order)
        cover[ids] = np.minimum(cover[ids], uncovered_radius(data, centers[ids], radii[ids], coeffs[ids],
                                                             own=own, rim=True))
    # Before shrinking, a mesh's leaf away from holes and borders is
    # refitted on larger supports (more points hold its surface to the data
    # across the ball): one within tolerance and on the data replaces it,
    # and no gap opens between the supports around it (shrunk leaves left
    # face areas in no support: on fertility 218 of its 238 pinhole pixels
    # over 14 views at 256^2, on horse 170 of 258).
    grow = np.flatnonzero(leaf & ~at_rim & (cover < 1.0)) if data.faces is not None else np.zeros(0, np.int64)
    data.info["regrown_leaves"] = 0
    if grow.size:
        report(0.875, f"refitting {grow.size} leaves off the data on larger supports")
        data.info["regrown_leaves"] = _grow_supports(data, options, nodes, grow, radii, cover)
    # Shrinking exposes zero-set parts the first samples missed: re-check
    # the shrunk leaves (denser seeds) until they pass.
    bad = np.flatnonzero(leaf & (cover < 1.0))
    shrunk = np.zeros(len(radii), dtype=bool)
    for round_ in range(SHRINK_ROUNDS):
        if bad.size == 0:
            break
        report(0.88 + 0.02 * round_, f"shrinking {bad.size} leaves to where the data is")
        factor = np.maximum(cover[bad] * SHRINK_MARGIN, MIN_SHRINK)
        radii[bad] *= factor
        # u_new = u / factor: term of degree d scales by factor^d; one more
        # 1 / factor keeps the gradient at unit size.
        coeffs[bad] *= scale_factors(factor) / factor[:, None]
        shrunk[bad] = True
        cover[bad] = uncovered_radius(data, centers[bad], radii[bad], coeffs[bad], coverage_seeds(SHRUNK_SEEDS))
        edge = _rim_can_lower(bad[at_rim[bad]], cover)
        if edge.size:
            cover[edge] = np.minimum(cover[edge], uncovered_radius(data, centers[edge], radii[edge], coeffs[edge],
                                                                   rim=True))
        bad = bad[cover[bad] < 1.0]
    nodes.radii = [radii]
    nodes.cover = [cover]
    data.info["shrunk_leaves"] = int(shrunk.sum())
    data.info["leaves_off_data"] = int(np.sum(leaf & (cover < 1.0)))
    if shrunk.any():
        # Points that no leaf covers any more get small leaves of their own,
        # siblings of the leaf that owned them (so that leaf stays a leaf).
        # "Covered": well inside some leaf (the surface near a point at the
        # very rim of its only leaf may lie just outside it).
        ids = np.flatnonzero(leaf)
        pid, _ = SphereIndex(centers[ids], radii[ids] * PATCH_RHO).point_pairs(data.points, sort=False)
        lost = np.setdiff1d(np.arange(len(data.points)), pid)
        data.info["patched_points"] = int(lost.size)
        if lost.size:
            report(0.97, f"{lost.size} points lost their cover: small leaves for them")
            c, r, ch = patch_nodes(data, options, lost)
            owner = point_owner(nodes, order)[lost]
            nodes.add(centers=c, radii=r, degrees=ch.degree, coeffs=ch.coeff, errors=ch.err, rms=ch.rms,
                      flips=ch.flips, counts=ch.counts, parents=nodes.parents[0][owner], leaf=np.ones(len(c), bool),
                      cover=ch.cover, level=nodes.level[0][owner] + 1,
                      first_point=np.zeros(len(c), np.int64), last_point=np.zeros(len(c), np.int64))
            nodes = nodes.flat()
    return nodes


def _grow_supports(data: FitData, options: FitOptions, nodes: NodeTable, ids: np.ndarray, radii: np.ndarray,
                   cover: np.ndarray) -> int:
    """Refit the leaves `ids` (drawing surface off the data) on supports
    GROWTH, GROWTH^2, ... (REGROW_STEPS) times larger around the same
    centre; the first fit within tolerance whose zero set stays on the data
    replaces the leaf (in place: radii, cover and the node table's fit).
    Returns how many were replaced."""
    todo = ids
    for step in range(1, REGROW_STEPS + 1):
        if todo.size == 0:
            break
        c = nodes.centers[0][todo]
        r = radii[todo] * GROWTH ** step
        offsets, members = data.index.radius_query(c, r)
        fits = fit_nodes(data.points, data.normals, c, r, offsets, members, options.max_degree,
                         options.normal_weight, options.curvature_weight)
        # As nodes that could split: only whether a fit stays on the data
        # matters (its coverage search stops at its first miss), and a
        # "leaf" among them is a fit within tolerance and on the data.
        ch = choose_degrees(data, options, c, r, fits, np.ones(todo.size, dtype=bool), (offsets, members))
        good = ch.leaf
        idx = todo[good]
        radii[idx] = r[good]
        cover[idx] = 1.0
        for name, col in (("degrees", ch.degree), ("coeffs", ch.coeff), ("errors", ch.err), ("rms", ch.rms),
                          ("flips", ch.flips), ("counts", ch.counts)):
            getattr(nodes, name)[0][idx] = col[good]
        todo = todo[~good]
    return int(ids.size - todo.size)


def _rim_can_lower(ids: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """The leaves among `ids` whose covered radius a rim check can still
    lower: every rim sample lies at RIM_RHO (to rounding), so a miss there
    cannot lower a radius already below it."""
    return ids[cover[ids] >= RIM_RHO * (1.0 - 1e-9)]


def _leaves_at_mesh_boundary(data: FitData, centers, radii, candidates) -> np.ndarray:
    """Indices of the candidate nodes whose support, grown by
    BOUNDARY_REACH, holds a vertex of a mesh's hole or border."""
    ids = np.flatnonzero(candidates)
    rim = data.boundary_vertices()
    if ids.size == 0 or rim.size == 0:
        return np.zeros(0, dtype=np.int64)
    _, sphere = SphereIndex(centers[ids], radii[ids] * BOUNDARY_REACH).point_pairs(data.points[rim], sort=False)
    return ids[np.unique(sphere)]


def point_owner(nodes: NodeTable, order: np.ndarray) -> np.ndarray:
    """The leaf whose octree cell holds each point (normalized-point ids)."""
    leaf = np.flatnonzero(nodes.leaf[0].astype(bool))
    first, last = nodes.first_point[0][leaf], nodes.last_point[0][leaf]
    counts = last - first
    pos = np.repeat(first - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    owner = np.full(len(order), -1, dtype=np.int64)
    owner[order[pos]] = np.repeat(leaf, counts)
    return owner
