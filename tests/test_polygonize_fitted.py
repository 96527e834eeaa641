"""A fitted scan's mesh is manifold: fit the bundled synthetic torus scan
(sample_models/torus_scan.ply, 30,000 noisy points on R = 1, a = 0.4) at
the default tolerance, polygonize it at the default resolution and check
the mesh: watertight (every edge in exactly two faces, used in opposite
directions) with the torus's Euler characteristic 0, no duplicate vertices,
no degenerate or zero-area triangles, vertices on the fitted zero set and
near the true torus.

The fitter's leaf supports form a shell only about one lattice cell thick,
so some lattice corners lie outside every support; the polygonizer extends
f a cell past the supports (docs/POLYGONIZE.md "Outside all supports").
Without that extension this mesh had ~700 boundary edges.
"""

from pathlib import Path

import numpy as np
import pytest

from slim_addon.core.mesh.field import SlimField
from slim_addon.core.fit import FitOptions, fit_scan, tolerance_for
from slim_addon.core.mesh.polygonize import mesh_edges, polygonize, zero_set_distance
from slim_addon.core.formats.scan_io import load_scan

SCAN = Path(__file__).resolve().parents[1] / "sample_models" / "torus_scan.ply"


@pytest.fixture(scope="module")
def fitted():
    scan = load_scan(SCAN)
    options = FitOptions()
    model = fit_scan(scan, options)
    mesh = polygonize(model)
    diagonal = float(np.linalg.norm(np.ptp(scan.points, axis=0)))
    return model, mesh, tolerance_for(options, diagonal)


def test_fitted_scan_mesh_is_watertight(fitted):
    _, mesh, _ = fitted
    topology = mesh.topology()
    edges, _ = mesh_edges(mesh.faces)
    print(f"{len(mesh.vertices)} vertices, {len(mesh.faces)} faces, {len(edges)} edges, {topology}")
    assert len(mesh.faces) > 10_000
    assert topology["boundary_edges"] == 0 and topology["nonmanifold_edges"] == 0
    assert topology["watertight"] and topology["winding_consistent"]
    assert topology["degenerate_faces"] == 0
    assert topology["components"] == 1
    assert topology["euler_number"] == 0  # a torus


def test_no_duplicate_vertices_and_no_zero_area_faces(fitted):
    _, mesh, _ = fitted
    assert len(np.unique(mesh.vertices, axis=0)) == len(mesh.vertices)
    assert len(np.unique(mesh.faces)) == len(mesh.vertices)  # no unused vertex either
    v = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    assert area.min() > 1e-6 * mesh.cell_size ** 2


def test_vertices_lie_on_the_fitted_surface_near_the_true_torus(fitted):
    model, mesh, tolerance = fitted
    fld = SlimField(model)
    covered = fld.evaluate(mesh.vertices).covered
    # Where the real f exists the vertices are on its zero set; the few in
    # gaps between supports are on the zero set of the extension.
    assert np.all(zero_set_distance(fld, mesh.vertices[covered]) < 1e-9)
    reach = mesh.stats["extension_reach"]
    assert 0 < reach <= 1.01 * mesh.cell_size
    assert mesh.stats["extended_vertices"] == np.sum(~covered) < 0.01 * len(covered)
    distance = zero_set_distance(fld, mesh.vertices, reach=reach)
    assert np.all(np.isfinite(distance)) and distance.max() < 1e-9
    v = mesh.vertices
    to_torus = np.abs(np.hypot(np.hypot(v[:, 0], v[:, 1]) - 1.0, v[:, 2]) - 0.4)
    assert np.quantile(to_torus, 0.99) < 2 * tolerance, (np.quantile(to_torus, 0.99), tolerance)
    # normals from the gradient point out of the tube
    tube_centre = np.concatenate([v[:, :2] / np.hypot(v[:, 0], v[:, 1])[:, None], np.zeros((len(v), 1))], axis=1)
    outward = np.einsum("ij,ij->i", mesh.normals, v - tube_centre)
    assert np.mean(outward > 0) > 0.999
