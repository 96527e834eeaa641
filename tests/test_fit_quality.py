"""What the fit report tells an artist to trust (issue 19): the outlier
clusters found (how many, where; dropped or kept by FitOptions.
remove_outliers) and the worst point of the scan-to-surface measure (where,
how far)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slim_addon.core.fit import FitOptions, fit_points, metrics
from slim_addon.core.fit.preparation import _inliers, outlier_report
from slim_addon.core.fit.spatial import PointIndex
from slim_addon.core.formats.model_io import load_model, save_model


def _sphere(n, seed):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p, p.copy()


def _with_fragments(seed=20):
    """A unit sphere plus two stray fragments far off it, each smaller than
    OUTLIER_CLUSTER_POINTS: 4 points near (30, 0, 0) and 3 near
    (0, -25, 5)."""
    p, n = _sphere(1500, seed)
    rng = np.random.default_rng(seed + 1)
    a = np.array([30.0, 0.0, 0.0]) + rng.normal(scale=0.05, size=(4, 3))
    b = np.array([0.0, -25.0, 5.0]) + rng.normal(scale=0.05, size=(3, 3))
    extra = np.r_[a, b]
    return np.r_[p, extra], np.r_[n, extra / np.linalg.norm(extra, axis=1, keepdims=True)], len(p)


def test_outlier_clusters_are_counted_and_located():
    pts, _, _ = _with_fragments()
    dist, nbrs = PointIndex(pts).knn(pts, 13)
    keep, label = _inliers(dist, nbrs)
    rep = outlier_report(pts, ~keep, label, dropped=True)
    assert rep["clusters"] == 2 and rep["points"] == 7 and rep["dropped"] is True
    first, second = rep["where"]
    assert first["points"] == 4 and second["points"] == 3  # largest first
    np.testing.assert_allclose(first["centre"], [30, 0, 0], atol=0.1)
    np.testing.assert_allclose(second["centre"], [0, -25, 5], atol=0.1)
    assert 0 < first["radius"] < 0.5
    assert outlier_report(pts, np.zeros(len(pts), bool), label, True) == {
        "clusters": 0, "points": 0, "dropped": True, "where": []}


def test_fit_report_lists_outliers_dropped_or_kept(tmp_path):
    pts, nrm, main = _with_fragments()
    dropped = fit_points(pts, nrm)
    fit = dropped.metadata["fit"]
    assert fit["dropped"]["outliers"] == 7 and fit["points_used"] == main
    assert fit["outliers"]["clusters"] == 2 and fit["outliers"]["dropped"] is True
    sphere_diag = float(np.linalg.norm(pts[:main].max(0) - pts[:main].min(0)))
    assert dropped.diagonal() < 2 * sphere_diag  # the fragments do not inflate the model
    kept = fit_points(pts, nrm, remove_outliers=False)
    kfit = kept.metadata["fit"]
    assert "outliers" not in kfit["dropped"] and kfit["points_used"] == len(pts)
    assert kfit["outliers"]["clusters"] == 2 and kfit["outliers"]["dropped"] is False
    assert kept.diagonal() > 10 * sphere_diag  # kept: fitted, far away
    # The report survives save and reload, as JSON.
    path = tmp_path / "kept.slim"
    save_model(kept, path)
    again = load_model(path).metadata["fit"]["outliers"]
    assert json.loads(json.dumps(again)) == kfit["outliers"]


def test_worst_point_is_where_the_fit_is_farthest():
    p, n = _sphere(2000, seed=22)
    model = fit_points(p, n)
    tol = model.metadata["fit"]["tolerance"]
    d = metrics.surface_distances(model, p, n, tol)
    s = metrics.summarize(d, p)
    w = s["worst"]
    assert w["distance"] == pytest.approx(s["max"]) and not w["unmatched"]
    np.testing.assert_allclose(w["position"], p[w["index"]])
    # A point moved off the surface along its normal becomes the worst one.
    q = p.copy()
    q[77] *= 1.0 + 2.5 * tol
    d2 = metrics.surface_distances(model, q, n, tol)
    w2 = metrics.summarize(d2, q)["worst"]
    assert w2["index"] == 77 and w2["distance"] == pytest.approx(2.5 * tol, rel=0.5)
    # An unmatched point (no surface along its normal line) is worse still.
    d2[5] = np.inf
    w3 = metrics.worst_point(d2, q)
    assert w3 == {"index": 5, "position": [float(v) for v in q[5]], "distance": None, "unmatched": True}
    assert "worst" not in metrics.summarize(d2)
    # The fit's own worst place, recorded without measuring: its worst leaf.
    wl = model.metadata["fit"]["worst_leaf"]
    leaves = np.flatnonzero(model.is_leaf)
    assert wl["node"] in leaves and wl["error"] == pytest.approx(model.errors[leaves].max())
    assert 0 < wl["error"] <= tol * (1 + 1e-6) and wl["centre"] == [float(v) for v in model.centers[wl["node"]]]


# ------------------------------------------------------------ what renders show
def test_pinholes_counts_small_enclosed_background_only():
    from slim_verify.quality import PINHOLE_MAX_PIXELS, pinholes

    yy, xx = np.mgrid[:96, :96]
    disc = (yy - 48) ** 2 + (xx - 48) ** 2 < 40 ** 2
    assert pinholes(disc) == 0  # the background around a silhouette is no hole
    holed = disc.copy()
    holed[30, 30] = holed[60, 50] = holed[50, 70] = False  # three single pixels
    holed[40:42, 40:42] = False  # one 2 x 2 hole
    assert pinholes(holed) == 7
    ring = holed & ((yy - 48) ** 2 + (xx - 48) ** 2 > 8 ** 2)  # a torus-like opening of ~200 px
    assert pinholes(ring) == 7
    big = disc.copy()
    big[10:10 + PINHOLE_MAX_PIXELS + 1, 48] = False  # one pixel over the limit: an opening, not a pinhole
    assert pinholes(big) == 0
    corner = np.ones((8, 8), bool)
    corner[0, :2] = False  # a small background patch at the image's edge: no pinhole
    assert pinholes(corner) == 0
    notch = disc.copy()
    notch[48, 6:12] = False  # a notch open to the outer background: not enclosed
    assert pinholes(notch) == 0


def test_a_closed_fit_shows_no_pinholes_and_smooth_normals():
    """A closed sphere scan: 14 views of the CPU reference render show no
    pinholes, and the fit's normal jumps between neighbouring pixels are
    no larger than the scan's own normal field's at the same pixels."""
    from slim_verify.quality import view_figures

    p, n = _sphere(3000, seed=23)
    views = view_figures(fit_points(p, n), p, n, resolution=96)
    assert views["pinholes"] == 0
    assert 0 < views["jump_fit"] <= views["jump_scan"]


def test_normal_jumps_see_a_dimple():
    from slim_verify.quality import jump_figure, normal_jumps

    yy, xx = np.mgrid[:64, :64].astype(np.float64)
    mask = np.ones((64, 64), bool)
    pos = np.dstack([xx, yy, np.zeros_like(xx)]) * 0.01
    smooth = np.dstack([0.002 * xx, np.zeros_like(xx), np.ones_like(xx)])
    dimpled = smooth.copy()
    r2 = (xx - 32) ** 2 + (yy - 32) ** 2
    dimpled[..., 0] += np.where(r2 < 9, 0.6 * (xx - 32) / 3, 0.0)  # a small pit
    assert jump_figure(normal_jumps(mask, smooth, pos, 0.01)) < 0.2
    assert jump_figure(normal_jumps(mask, dimpled, pos, 0.01)) > 5.0
    far = pos.copy()
    far[:, 32:, 2] += 1.0  # a step: two sheets, no jump counted across it
    assert normal_jumps(mask, smooth, far, 0.01).size == 64 * 63 * 2 - 64


def test_scan_table_verdict_and_closedness():
    """bench/section_scans.py: a closed mesh is one whose every edge has two
    faces; the bar column says what misses (max over 1 tol with the worst
    point, unmatched points, pinholes on a closed scan) or "ok"."""
    import trimesh

    from bench.section_scans import is_closed, verdict

    ball = trimesh.creation.icosphere(subdivisions=1)
    assert is_closed(np.asarray(ball.faces)) and not is_closed(np.asarray(ball.faces)[1:]) and not is_closed(None)
    row = {"max": 1.0, "unmatched": 0, "kind": "closed mesh", "pinholes": 0, "worst": None}
    assert verdict(row) == "ok"
    assert verdict({**row, "kind": "open mesh", "pinholes": 9}) == "ok"  # an open scan's holes are its own
    bad = verdict({**row, "max": 1.5, "worst": {"position": [1.0, 2.0, 3.0]}, "unmatched": 2, "pinholes": 4})
    assert bad == "max 1.50 tol at (1, 2, 3); 2 points unmatched (a hole or lost thin part); 4 pinhole pixels"


def test_mesh_mask_covers_a_meshes_silhouette():
    """mesh_mask: an octahedron seen along an axis covers a square turned
    45 degrees (|x| + |y| <= 1), pixel centres exactly."""
    from slim_addon.core.render.camera import Camera
    from slim_verify.quality import mesh_mask

    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    cam = Camera.framing(np.zeros(3), 1.0, 40, 40, projection="orthographic", direction=(0.0, 0.0, -1.0),
                         up=(0.0, 1.0, 0.0))
    m = mesh_mask(cam, v, f)
    right, up, _ = cam.basis()
    nx, ny = cam.pixel_ndc()
    o, _ = cam.rays_for_ndc(nx, ny)
    x, y = o @ right, o @ up
    inside = np.abs(x) + np.abs(y)
    sure = (inside < 0.98) | (inside > 1.02)  # away from the edges' pixel centres
    assert m.sum() > 0 and np.array_equal(m[sure], (inside < 1)[sure])


def test_pinholes_ignore_openings_the_scan_has():
    """With the scan's own mask, an enclosed background pixel the scan
    shows too (its own opening) is no pinhole; one inside its surface is."""
    from slim_verify.quality import pinholes

    fit = np.ones((20, 20), dtype=bool)
    fit[5, 5] = fit[12, 12] = False
    scan = np.ones((20, 20), dtype=bool)
    scan[5, 5] = False  # the scan is open there too
    assert pinholes(fit) == 2
    assert pinholes(fit, scan_mask=scan) == 1


def test_a_coarse_closed_scan_renders_without_pinholes():
    """fertility.off (4.5K vertices, 9K faces, genus 4; ../shared/scans),
    default options: its long faces, and the supports of leaves shrunk off
    the data, leave gaps between the leaves' supports around the vertices,
    which closure.close_gaps (on by default for a closed mesh) fills where
    a leaf can do so on the data; 14 views of the CPU reference at 128^2
    show almost no pinhole against the scan's own silhouette (54 pixels
    without the closure stage; the few left are gaps no leaf on the data
    closes, and rays grazing a leaf's surface at its support's rim)."""
    from pathlib import Path

    from slim_addon.core.fit import fit_scan
    from slim_addon.core.formats.scan_io import load_scan
    from slim_addon.core.render.raycast import render
    from slim_addon.core.render.options import RenderOptions
    from slim_verify.quality import mesh_mask, pinholes

    path = Path(__file__).resolve().parents[1].parent / "shared" / "scans" / "fertility.off"
    if not path.exists():
        pytest.skip(f"real scan {path} is not available (see SOURCES.md in the shared scans folder)")
    scan = load_scan(path)
    model = fit_scan(scan, FitOptions())
    assert model.metadata["fit"]["gap_leaves"] > 0
    holes = [pinholes(render(model, cam, RenderOptions(), dtype=np.float64)["mask"],
                      scan_mask=mesh_mask(cam, scan.points, scan.faces))
             for cam in metrics.view_cameras(model, resolution=128)]
    assert sum(holes) <= 5, holes
