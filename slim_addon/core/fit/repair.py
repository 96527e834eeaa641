"""Repair after the octree: leaves that still draw surface where there is
no data (open boundaries, holes; for point clouds also sheets that leave
the slab of the points) are shrunk until they do not; leaves at a mesh's
holes and borders also have their zero set's rim curve sampled every
RIM_SPACING tolerances; points no leaf covers any more get patch leaves."""

from __future__ import annotations

import numpy as np

from ..model.polynomial import scale_factors
from .constants import BOUNDARY_REACH, MIN_SHRINK, PATCH_RHO, RIM_RHO, SHRINK_MARGIN, SHRINK_ROUNDS, SHRUNK_SEEDS
from .coverage import coverage_seeds, uncovered_radius
from .octree import NodeTable
from .options import FitOptions, Progress
from .preparation import FitData
from .selection import patch_nodes
from .sphere_index import spheres_holding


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
        pid, _ = spheres_holding(data.points, centers[ids], radii[ids] * PATCH_RHO)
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
    _, sphere = spheres_holding(data.points[rim], centers[ids], radii[ids] * BOUNDARY_REACH)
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
