"""Which fit a node keeps: the lowest degree within tolerance whose zero set
stays on the data (else a split, or the best fit a leaf that cannot split
has); leaves still over tolerance refitted on supports of their k nearest
points, down to one point's tangent plane; small patch leaves for points
the repair left uncovered; planes for nodes whose fits all failed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.polynomial import N_MONOMIALS
from .constants import (COVERAGE_FACTOR, GAP_SUPPORT_POINTS, SMALL_SUPPORT_MIN_POINTS, SMALL_SUPPORT_POINTS,
                        SUPPORT_MARGIN)
from .coverage import uncovered_radius
from .local_fit import LocalFits, fit_nodes
from .options import FitOptions
from .preparation import FitData


@dataclass
class Choice:
    """Per node: the chosen degree and fit, and what became of it."""
    degree: np.ndarray
    coeff: np.ndarray
    err: np.ndarray
    rms: np.ndarray
    flips: np.ndarray
    counts: np.ndarray
    cover: np.ndarray  # covered radius: 1 = checked fine, < 1 = off the data there, -1 = unchecked
    within: np.ndarray  # met the tolerance
    leaf: np.ndarray


def choose_degrees(data: FitData, opts: FitOptions, c, r, fits: LocalFits, can_split, own=None) -> Choice:
    """The lowest degree within tolerance whose zero set stays on the data
    makes a leaf; nodes that fit but leave the data split when they can
    (else keep their best-covered degree for the repair); the rest split, or
    keep their lowest-error fit when they cannot."""
    ok = (fits.err_max <= data.tol) & (fits.flips == 0)
    ok[:, opts.max_degree:] = False
    degree = np.zeros(len(c), dtype=np.int64)
    rad = np.full((len(c), 3), -1.0)  # covered radius per degree; -1 = not tried
    for deg in range(1, opts.max_degree + 1):
        sel = np.flatnonzero(ok[:, deg - 1] & (degree == 0))
        if sel.size == 0:
            continue
        if opts.coverage:
            mine = None if own is None else (own[0][sel], own[0][sel + 1], own[1])
            # Only a node that cannot split may keep a fit off the data
            # (forced_cover below): only its covered radius is wanted.
            rad[sel, deg - 1] = uncovered_radius(data, c[sel], r[sel], fits.coeffs[sel, deg - 1], own=mine,
                                                 exact=~can_split[sel])
        else:
            rad[sel, deg - 1] = 1.0
        degree[sel[rad[sel, deg - 1] >= 1.0]] = deg
    within = ok.any(axis=1)
    fitted = degree > 0
    forced_cover = within & ~fitted & ~can_split
    degree[forced_cover] = np.argmax(rad[forced_cover], axis=1) + 1
    cover = np.where(forced_cover, rad.max(axis=1), np.where(fitted, 1.0, -1.0))
    leaf = fitted | forced_cover | ~can_split
    none = degree == 0
    finite = np.where(np.isfinite(fits.err_max[:, :opts.max_degree]), fits.err_max[:, :opts.max_degree], np.inf)
    degree[none] = np.argmin(finite[none], axis=1) + 1
    rows = np.arange(len(c))
    coeff = fits.coeffs[rows, degree - 1].copy()
    err = fits.err_max[rows, degree - 1].copy()
    rms = fits.err_rms[rows, degree - 1].copy()
    flips = fits.flips[rows, degree - 1].copy()
    return Choice(degree, coeff, err, rms, flips, fits.counts.copy(), np.where(leaf, cover, 1.0), within, leaf)



def refit_small_supports(data: FitData, opts: FitOptions, c, r, ch: Choice, rows, start, end, order) -> None:
    """For leaves over tolerance: supports holding only the k nearest points
    (k in SMALL_SUPPORT_POINTS; still covering the cell's own points), refitted; the
    largest k within tolerance replaces the node (in place).  With k = 1 the
    node is the point's tangent plane: an exact fit."""
    counts = end[rows] - start[rows]
    seg = np.repeat(np.arange(rows.size), counts)
    pos = np.repeat(start[rows] - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    own = np.zeros(rows.size)
    np.maximum.at(own, seg, np.linalg.norm(data.points[order[pos]] - c[rows][seg], axis=1))
    radius, sub = _k_supports(data, opts, c[rows], SUPPORT_MARGIN * own, r[rows], require_cover=False)
    better = sub.within
    idx = rows[better]
    r[idx] = radius[better]
    for name in ("degree", "coeff", "err", "rms", "flips", "counts", "cover", "within"):
        getattr(ch, name)[idx] = getattr(sub, name)[better]


def _k_supports(data: FitData, opts: FitOptions, centres, min_radius, max_radius, require_cover: bool,
                ks=SMALL_SUPPORT_POINTS):
    """Fits on supports around `centres` holding their k nearest points,
    k in SMALL_SUPPORT_POINTS: per centre the largest k within tolerance (and, with
    require_cover, on the data).  Returns (radius, Choice); centres that
    none fits keep within = False."""
    n = len(centres)
    kmax = ks[0] + 1
    dist, _ = data.index.knn(centres, kmax)
    radius = np.full(n, np.nan)
    out = None
    todo = np.arange(n)
    for k in ks:
        if todo.size == 0:
            break
        dk, dk1 = dist[todo, k - 1], dist[todo, k]
        rad = np.where(np.isfinite(dk1), 0.5 * (dk + dk1), SUPPORT_MARGIN * dk)
        rad = np.clip(rad, min_radius[todo], max_radius[todo])
        rad = np.maximum(rad, 1e-9)
        offsets, members = data.index.radius_query(centres[todo], rad)
        fits = fit_nodes(data.points, data.normals, centres[todo], rad, offsets, members, opts.max_degree,
                         opts.normal_weight, opts.curvature_weight, min_points=SMALL_SUPPORT_MIN_POINTS)
        sub = choose_degrees(data, opts, centres[todo], rad, fits, np.zeros(todo.size, dtype=bool), (offsets, members))
        if out is None:
            out = Choice(*(np.zeros((n,) + getattr(sub, f).shape[1:], getattr(sub, f).dtype)
                            for f in Choice.__dataclass_fields__))
        good = sub.within & (sub.cover >= 1.0) if require_cover else sub.within
        # The last k keeps whatever it got, so every centre has a node.
        keep = good | (k == ks[-1])
        for name in Choice.__dataclass_fields__:
            getattr(out, name)[todo[keep]] = getattr(sub, name)[keep]
        out.within[todo[keep]] = good[keep]
        radius[todo[keep]] = rad[keep]
        todo = todo[~keep]
    return radius, out


def patch_nodes(data: FitData, opts: FitOptions, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, Choice]:
    """Small leaves centred on the points `ids` that no leaf covers any more
    (after shrinking; a few points along the data's edges): the largest
    k-nearest support within tolerance and on the data, else the point's
    tangent plane in a support no larger than the coverage allowance (so it
    cannot leave the data)."""
    c = data.points[ids]
    radius, ch = _k_supports(data, opts, c, np.full(ids.size, 1e-9), np.full(ids.size, np.inf), True)
    plane = ~ch.within
    radius[plane] = np.minimum(radius[plane], COVERAGE_FACTOR * data.tol)
    ch.cover[plane] = 1.0
    return c, radius, ch


def patch_centres(data: FitData, opts: FitOptions, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, Choice]:
    """patch_nodes for centres that are not scan points (closure.py: points
    on a mesh's faces between supports), trying larger supports first
    (GAP_SUPPORT_POINTS): one leaf then closes more of a gap."""
    centres = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 3)
    radius, ch = _k_supports(data, opts, centres, np.full(len(centres), 1e-9), np.full(len(centres), np.inf), True,
                             GAP_SUPPORT_POINTS)
    return centres, radius, ch


def fallback_planes(data: FitData, c, r, offsets, members, rows):
    """A plane through the points' centroid with their mean normal, for
    nodes whose polynomial fits all failed (too few or degenerate points);
    a node with no points at all gets a plane through its centre."""
    counts = offsets[rows + 1] - offsets[rows]
    seg = np.repeat(np.arange(rows.size), counts)
    pos = np.repeat(offsets[rows] - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
    ids = members[pos]
    u = (data.points[ids] - c[seg]) / r[seg, None]
    mean_u = np.zeros((rows.size, 3))
    np.add.at(mean_u, seg, u)
    mean_u /= np.maximum(counts, 1)[:, None]
    nrm = np.zeros((rows.size, 3))
    np.add.at(nrm, seg, data.normals[ids])
    length = np.linalg.norm(nrm, axis=1)
    nrm = np.where(length[:, None] > 0, nrm / np.where(length > 0, length, 1.0)[:, None], [0.0, 0.0, 1.0])
    k = np.zeros((rows.size, N_MONOMIALS))
    k[:, 1:4] = nrm
    k[:, 0] = -np.einsum("ij,ij->i", nrm, mean_u)
    err = np.zeros(rows.size)
    np.maximum.at(err, seg, np.abs(np.einsum("ij,ij->i", u, nrm[seg]) + k[seg, 0]))
    err = np.where(counts > 0, err * r, r)
    return k, np.ones(rows.size, dtype=np.int64), err, err.copy()
