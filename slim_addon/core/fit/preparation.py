"""Preparation: a cleaned Scan becomes the fitter's working data (FitData):
outlier clusters dropped, the box centred and scaled to a unit diagonal (so
a 1e6 offset costs no precision), local point spacing, normals estimated
(PCA + propagation) where the scan has none or they disagree, and for point
clouds the curvature and noise the coverage test allows for."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SlimInputError
from ..formats.scan_io import Scan
from .constants import (
    BEND_NEIGHBOURS,
    COLLINEAR_RATIO,
    INSIDE_OUT_FRACTION,
    OUTLIER_CLUSTER_FRACTION,
    OUTLIER_CLUSTER_POINTS,
    OUTLIER_CUT,
    OUTLIER_LISTED,
    OUTLIER_MIN_POINTS,
    OUTLIER_NEIGHBOURS,
    REORIENT_DISAGREEMENT,
    SPACING_NEIGHBOUR,
)
from .normals import DEFAULT_K, connected_components, estimate_normals, orient_normals
from .options import FitOptions, Progress, tolerance_for
from .spatial import PointIndex


@dataclass
class FitData:
    """A scan in the normalized frame (centred, unit diagonal) with what every
    stage needs of it; `info` collects facts for the model's metadata."""

    points: np.ndarray  # normalized: centred, unit diagonal
    normals: np.ndarray
    faces: np.ndarray | None
    spacing: np.ndarray  # (N,) local point spacing
    index: PointIndex
    tol: float  # normalized tolerance
    scale: float  # model units per normalized unit
    offset: np.ndarray
    diag: float  # model units
    oriented: bool
    bend: np.ndarray | None = None  # (N,) clouds: height over the tangent plane / along^2 (bending)
    bend_spread: np.ndarray | None = None  # (N,) ... and how much it varies around the point
    roughness: np.ndarray | None = None  # (N,) ... and how far its neighbours scatter off it (noise)
    info: dict = field(default_factory=dict)
    rings: tuple | None = None  # mesh: (offsets, triangle ids) around each vertex, TriangleTable, face sags; built on first use

    def boundary_vertices(self) -> np.ndarray:
        """A mesh's vertices on edges that only one triangle uses (the rims
        of its holes and open borders); empty for a point cloud."""
        if self.faces is None or len(self.faces) == 0:
            return np.zeros(0, dtype=np.int64)
        f = self.faces
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        key = edges[:, 0] * np.int64(len(self.points)) + edges[:, 1]
        uniq, counts = np.unique(key, return_counts=True)
        single = uniq[counts == 1]
        return np.unique(np.concatenate([single // len(self.points), single % len(self.points)]))



def prepare(scan: Scan, options: FitOptions, report: Progress) -> FitData:
    report(0.0, "preparing points")
    pts = scan.points
    info: dict = {"input_points": int(len(pts)), "dropped": dict(scan.dropped), "source": scan.source}
    if len(pts) < 3:
        raise SlimInputError(f"{scan.source}: {len(pts)} distinct point(s); a surface needs at least 3")
    normals = scan.normals
    faces = scan.faces
    k = min(DEFAULT_K + 1, len(pts))
    index = PointIndex(pts)
    dist, nbrs = index.knn(pts, k)
    if len(pts) >= OUTLIER_MIN_POINTS:
        keep, label = _inliers(dist, nbrs)
        info["outliers"] = outlier_report(pts, ~keep, label, options.remove_outliers)
    if options.remove_outliers and len(pts) >= OUTLIER_MIN_POINTS:
        if not keep.all():
            info["dropped"]["outliers"] = int((~keep).sum())
            if faces is not None:
                faces = faces[np.all(keep[faces], axis=1)]
                faces = (np.cumsum(keep) - 1)[faces] if len(faces) else None
            pts = pts[keep]
            normals = None if normals is None else normals[keep]
            index = PointIndex(pts)
            dist, nbrs = index.knn(pts, k)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    if not diag > 0:
        raise SlimInputError(f"{scan.source}: all points coincide")
    p = (pts - centre) / diag
    _check_spread(p, scan.source)
    tol_abs = tolerance_for(options, diag)
    tol = tol_abs / diag
    if tol >= 0.5:
        raise SlimInputError(f"tolerance {tol_abs:g} is not smaller than half the scan's diagonal ({diag:g})")
    # Neighbours do not change under the normalization; distances scale.
    index = PointIndex(p)
    dist = dist / diag
    report(0.02, "neighbourhoods")
    spacing = dist[:, min(SPACING_NEIGHBOUR, k - 1)]
    estimated = False
    oriented = True
    if normals is None:
        report(0.04, "estimating normals")
        normals, _ = estimate_normals(p, neighbours=nbrs)
        normals, components = orient_normals(p, normals, neighbours=nbrs)
        estimated = True
        info["normal_components"] = int(components)
        # A guessed global sign cannot be trusted for culling.
        oriented = False
    elif faces is None and _disagreement(normals, nbrs) > REORIENT_DISAGREEMENT:
        # Given but partly flipped normals: make them consistent, keeping
        # the sign most of the file's normals have.
        fixed, components = orient_normals(p, normals, neighbours=nbrs)
        if np.sum(np.einsum("ij,ij->i", fixed, normals)) < 0:
            fixed = -fixed
        info["normals_reoriented"] = int(np.sum(np.einsum("ij,ij->i", fixed, normals) < 0))
        normals = fixed
    if not estimated and faces is None:
        # Nearly every normal pointing at the middle: the file has them inside out.
        inward = np.mean(np.einsum("ij,ij->i", normals, p - p.mean(axis=0)) < 0)
        if inward > INSIDE_OUT_FRACTION:
            normals = -normals
            info["normals_flipped"] = True
    info["normals"] = "estimated" if estimated else "given"
    bend, spread, rough = (None, None, None) if faces is not None else bending(p, normals, nbrs)
    return FitData(p, normals, faces, spacing, index, tol, diag, centre, diag, oriented, bend, spread, rough, info)


def bending(p: np.ndarray, normals: np.ndarray, nbrs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point of a cloud: the surface's height over its tangent plane is
    about bend x along^2, give or take spread x along^2, and its neighbours
    scatter off that by `rough` (RMS; noise).  From the normal curvature
    towards each of its nearest neighbours q,
    k_q = (n_q - n_p) . (q - p) / |q - p|^2 (n_q turned to agree with n_p):
    bend = -mean(k_q) / 2, spread = max |k_q - mean| / 2."""
    j = nbrs[:, 1:BEND_NEIGHBOURS + 1]
    ok = j >= 0
    j = np.where(ok, j, 0)
    dq = p[j] - p[:, None, :]
    nq = normals[j]
    nq = np.where((np.einsum("ikj,ij->ik", nq, normals) < 0)[..., None], -nq, nq)
    d2 = np.einsum("ikj,ikj->ik", dq, dq)
    ok &= d2 > 0
    k = np.einsum("ikj,ikj->ik", nq - normals[:, None, :], dq) / np.where(ok, d2, 1.0)
    count = np.maximum(ok.sum(axis=1), 1)
    mean = np.where(ok, k, 0.0).sum(axis=1) / count
    spread = np.where(ok, np.abs(k - mean[:, None]), 0.0).max(axis=1)
    bend = -0.5 * mean
    # Roughness: the neighbours' RMS height off the bent surface (noise).
    h = np.einsum("ikj,ij->ik", dq, normals)
    a2 = d2 - h * h
    rough = np.sqrt(np.where(ok, (h - bend[:, None] * a2) ** 2, 0.0).sum(axis=1) / count)
    return bend, 0.5 * spread, rough


def _inliers(dist: np.ndarray, nbrs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Small clusters far from everything else: components of the
    OUTLIER_NEIGHBOURS-nearest-neighbour graph cut at OUTLIER_CUT x the
    median distance to the last of them that hold fewer than
    max(OUTLIER_CLUSTER_POINTS, OUTLIER_CLUSTER_FRACTION) of the points.
    Returns (inlier mask, component label per point)."""
    n = len(dist)
    k = min(OUTLIER_NEIGHBOURS + 1, dist.shape[1])
    cut = OUTLIER_CUT * float(np.median(dist[:, k - 1]))
    src = np.repeat(np.arange(n), k - 1)
    dst = nbrs[:, 1:k].ravel()
    ok = (dst >= 0) & (dist[:, 1:k].ravel() <= cut)
    label = connected_components(n, src[ok], dst[ok])
    _, inverse, counts = np.unique(label, return_inverse=True, return_counts=True)
    small = counts[inverse] < max(OUTLIER_CLUSTER_POINTS, int(OUTLIER_CLUSTER_FRACTION * n))
    if small.all():
        return np.ones(n, dtype=bool), label
    return ~small, label


def outlier_report(points: np.ndarray, outlier: np.ndarray, label: np.ndarray, dropped: bool) -> dict:
    """What the fit report says of the outlier clusters found: how many
    clusters and points, whether they were dropped (FitOptions.
    remove_outliers) or kept, and where the largest OUTLIER_LISTED are
    (centre and radius in model units, point count), largest first."""
    out = {"clusters": 0, "points": int(outlier.sum()), "dropped": bool(dropped), "where": []}
    if not outlier.any():
        return out
    ids, inverse, counts = np.unique(label[outlier], return_inverse=True, return_counts=True)
    pts = points[outlier]
    centre = np.zeros((len(ids), 3))
    np.add.at(centre, inverse, pts)
    centre /= counts[:, None]
    radius = np.zeros(len(ids))
    np.maximum.at(radius, inverse, np.linalg.norm(pts - centre[inverse], axis=1))
    out["clusters"] = int(len(ids))
    for j in np.argsort(-counts, kind="stable")[:OUTLIER_LISTED]:
        out["where"].append({"points": int(counts[j]), "centre": [float(v) for v in centre[j]],
                             "radius": float(radius[j])})
    return out


def _check_spread(p: np.ndarray, source: str) -> None:
    """A surface needs points that span two dimensions."""
    cov = np.cov(p.T)
    w = np.linalg.eigvalsh(cov)
    if w[1] <= COLLINEAR_RATIO * max(w[2], 1e-300):
        raise SlimInputError(f"{source}: the points are collinear; they span no surface")


def _disagreement(normals: np.ndarray, nbrs: np.ndarray) -> float:
    """Fraction of neighbour pairs whose normals point opposite ways."""
    j = nbrs[:, 1:]
    ok = j >= 0
    cos = np.einsum("ij,ikj->ik", normals, normals[np.where(ok, j, 0)])
    return float(np.mean(cos[ok] < -0.5)) if ok.any() else 0.0

