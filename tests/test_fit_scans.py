"""Issue 4's quality bar on real scans (../shared/scans; skipped when absent).

Meshes (bunny, armadillo, a photogrammetry vase) at the default tolerance
(1e-3 of the diagonal): every input point's distance to the RENDERED
surface has p99 <= tolerance and max <= 3 x tolerance, and every surface
pixel seen from the 14 standard directions lies within 3 x tolerance plus
the scan's noise of the scan's triangles (256 x 256 views, as bench/fit.py
measures).  LiDAR and stereo clouds without normals (subsampled to keep the
suite fast) fit without trouble.  Measured on this shared 2-core machine:
about 75 s for the file (bunny 17 s, armadillo 15 s, vase 28 s, clouds 14 s).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from slim_addon.core.fit import metrics
from slim_addon.core.fit import fit_scan
from slim_addon.core.fit.normals import estimate_normals
from slim_addon.core.formats.scan_io import load_scan, scan_from_arrays
from slim_addon.core.fit.spatial import PointIndex

SCANS = Path(__file__).resolve().parents[1].parent / "shared" / "scans"


def scan_path(name: str) -> Path:
    path = SCANS / name
    if not path.exists():
        pytest.skip(f"real scan {path} is not available (see SOURCES.md in the shared scans folder)")
    return path


def noise_level(points: np.ndarray) -> float:
    """The scan's noise: median RMS residual of quadric height fits to each
    point's 16 nearest neighbours (in their PCA frame)."""
    _, nb = PointIndex(points).knn(points, 16)
    q = points[nb] - points[:, None, :]
    c = q - q.mean(axis=1, keepdims=True)
    _, v = np.linalg.eigh(np.einsum("bki,bkj->bij", c, c))
    local = np.einsum("bki,bij->bkj", q, v)
    h, x, y = local[..., 0], local[..., 1], local[..., 2]
    a = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1)
    sol = np.linalg.solve(np.einsum("bki,bkj->bij", a, a) + 1e-18 * np.eye(6), np.einsum("bki,bk->bi", a, h))
    res = h - np.einsum("bki,bi->bk", a, sol)
    return float(np.median(np.sqrt((res**2).mean(axis=1))))


# The three quality-bar scans, all in every run (~20 s each).
MESHES = ["bunny/bun_zipper.ply", "armadillo.obj", "photogrammetry/sea_vase.ply"]


@pytest.mark.parametrize("name", MESHES)
def test_mesh_scans_meet_the_quality_bar(name):
    scan = load_scan(scan_path(name))
    t0 = time.perf_counter()
    model = fit_scan(scan)
    seconds = time.perf_counter() - t0
    tol = model.metadata["fit"]["tolerance"]
    dist = metrics.surface_distances(model, scan.points, scan.normals, tol)
    s = metrics.summarize(dist)
    noise = noise_level(scan.points)
    drawn = metrics.invented_surface(model, scan.points, scan.faces, resolution=256)
    inv = metrics.summarize(drawn)
    print(f"\n{name}: {len(scan.points)} points -> {model.node_count} nodes ({int(model.is_leaf.sum())} leaves) "
          f"in {seconds:.1f} s; scan->surface p99 {s['p99'] / tol:.2f} tol, max {s['max'] / tol:.2f} tol; "
          f"surface->scan max {inv['max'] / tol:.2f} tol over {inv['count']} pixels; noise {noise / tol:.2f} tol")
    model.validate()
    assert s["unmatched"] == 0
    assert s["p99"] <= tol and s["max"] <= 3 * tol
    assert inv["count"] > 50_000 and inv["unmatched"] == 0
    assert inv["max"] <= 3 * tol + noise


@pytest.mark.parametrize("name,step", [("pointclouds/lidar_autzen_trim.ply", 4),
                                       ("pointclouds/stereo_table_scene_mug.ply", 8)])
def test_point_clouds_without_normals_fit(name, step):
    full = load_scan(scan_path(name))
    assert full.normals is None
    scan = scan_from_arrays(full.points[::step])
    t0 = time.perf_counter()
    model = fit_scan(scan)
    seconds = time.perf_counter() - t0
    model.validate()
    assert not model.oriented and np.all(np.isfinite(model.coeffs))
    tol = model.metadata["fit"]["tolerance"]
    normals, _ = estimate_normals(scan.points)
    s = metrics.summarize(metrics.surface_distances(model, scan.points, normals, tol))
    print(f"\n{name} (every {step}th point, {len(scan.points)}): {model.node_count} nodes in {seconds:.1f} s; "
          f"p99 {s['p99'] / tol:.2f} tol, max {s['max'] / tol:.2f} tol, {s['unmatched']} unmatched "
          f"(dropped {model.metadata['fit']['dropped']})")
    # Outliers the fitter drops have no surface; everything else does.
    assert s["unmatched"] <= 0.02 * len(scan.points)
    assert s["p99"] <= 3 * tol
