"""The lean render mesh (core/mesh/render_mesh.py, simplify.py): within its
measured error of the surface, watertight where the surface is closed,
fewer triangles than the uniform polygonizer at the same error, clear
errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest

from slim_verify import shapes
from slim_addon.core import defaults
from slim_addon.core.errors import SlimCancelled, SlimError, SlimInputError
from slim_addon.core.mesh import SlimField, mesh_topology, polygonize, zero_set_distance
from slim_addon.core.mesh.measure import mesh_edges
from slim_addon.core.mesh.simplify import simplify
from slim_addon.core.mesh.render_mesh import (RenderMesh, build_render_mesh, default_render_resolution,
                                              measure_error)
from slim_addon.core.model import SlimModel

# Flat on top and bottom, tightly curved at the rim: an exact model (every
# node is the ellipsoid), so its zero set is the analytic surface.
AXES = (1.0, 0.8, 0.2)
RESOLUTION = 1 / 48


@pytest.fixture(scope="module")
def disc() -> SlimModel:
    return shapes.ellipsoid(axes=AXES, n_nodes=320)


@pytest.fixture(scope="module")
def disc_mesh(disc) -> RenderMesh:
    return build_render_mesh(disc, RESOLUTION)


def _diagonal(model) -> float:
    lo, hi = SlimField(model).bounds()
    return float(np.linalg.norm(hi - lo))


def _dense_samples(mesh, per_face: int = 12, seed: int = 0) -> np.ndarray:
    lam = np.random.default_rng(seed).dirichlet((1.0, 1.0, 1.0), size=(len(mesh.faces), per_face))
    return np.einsum("fsk,fkj->fsj", lam, mesh.vertices[mesh.faces]).reshape(-1, 3)


def test_mesh_is_within_its_expected_error_of_the_surface(disc, disc_mesh):
    mesh = disc_mesh
    assert mesh.expected_error > 0 and mesh.seconds > 0
    assert mesh.cell_size == pytest.approx(RESOLUTION * _diagonal(disc))
    points = _dense_samples(mesh)
    # Independently: the analytic ellipsoid (the exact model's zero set) ...
    true = shapes.Ellipsoid((0.0, 0.0, 0.0), AXES).distance(points)
    assert true.max() <= 1.05 * mesh.expected_error
    # ... and the field's own zero set along the gradient (Newton path length).
    path = zero_set_distance(SlimField(disc), points, along_gradient=True)
    assert np.all(np.isfinite(path)) and path.max() <= 1.05 * mesh.expected_error
    # The bound is not slack either: the surface does come that close to it.
    assert true.max() >= 0.8 * mesh.expected_error
    # Vertices on the surface, normals the field's unit gradient (outward).
    assert shapes.Ellipsoid((0.0, 0.0, 0.0), AXES).distance(mesh.vertices).max() < 1e-8
    grad = SlimField(disc).evaluate(mesh.vertices, with_gradient=True).gradient
    unit = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    assert np.abs(mesh.normals - unit).max() < 1e-5  # the polygonizer takes them one Newton step early
    assert mesh.stats["p99_error"] <= mesh.expected_error
    assert mesh.stats["unmeasured_samples"] == 0 and mesh.stats["extension_samples"] == 0


def test_closed_surface_stays_watertight_and_outward(disc_mesh):
    mesh = disc_mesh
    topo = mesh_topology(mesh.faces, len(mesh.vertices))
    assert topo["watertight"] and topo["winding_consistent"] and topo["nonmanifold_edges"] == 0
    assert topo["components"] == 1 and topo["euler_number"] == 2 and topo["degenerate_faces"] == 0
    edges, face_edges = mesh_edges(mesh.faces)
    assert np.all(np.bincount(face_edges.ravel(), minlength=len(edges)) == 2)
    assert len(np.unique(np.sort(mesh.faces, axis=1), axis=0)) == len(mesh.faces)
    assert np.array_equal(np.unique(mesh.faces), np.arange(len(mesh.vertices)))
    tri = mesh.vertices[mesh.faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.linalg.norm(face_n, axis=1) > 0)
    # Every face agrees with the gradient normals at its corners (outward).
    assert np.einsum("fj,fkj->fk", face_n, mesh.normals[mesh.faces]).min() > 0


def test_collapse_to_the_topological_limit_keeps_a_closed_manifold(disc):
    """With a tolerance of ten cells only the link condition and the shape
    checks stop the collapses: the mesh must still be a closed 2-manifold of
    the same genus, with no doubled faces."""
    fld = SlimField(disc)
    base = polygonize(fld, 1 / 24, relative=True)
    V, N, F, stats = simplify(fld, base.vertices, base.normals, base.faces, 10 * base.cell_size)
    topo = mesh_topology(F, len(V))
    assert len(F) < len(base.faces) / 20 and stats["collapses"] > 0
    assert topo["watertight"] and topo["winding_consistent"] and topo["nonmanifold_edges"] == 0
    assert topo["euler_number"] == 2 and topo["components"] == 1 and topo["degenerate_faces"] == 0
    assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)
    assert np.array_equal(np.unique(F), np.arange(len(V)))


def test_fewer_triangles_than_uniform_polygonize_at_the_same_error(disc, disc_mesh):
    fld = SlimField(disc)
    uniform = []
    for divisions in (16, 24, 32, 48, 64, 96):
        mesh = polygonize(fld, 1 / divisions, relative=True)
        dist, covered = measure_error(fld, mesh.vertices, mesh.faces)
        uniform.append((float(dist[covered].max()), len(mesh.faces)))
    # The coarsest uniform mesh that is as close to the surface as the lean one.
    as_good = [faces for error, faces in uniform if error <= disc_mesh.expected_error]
    assert as_good, uniform
    assert 3 * len(disc_mesh.faces) < min(as_good)
    # And the lean mesh is much coarser than the polygonizer's at its own cell.
    assert disc_mesh.stats["polygonized_faces"] > 3 * len(disc_mesh.faces)


def test_open_surface_keeps_its_boundary():
    model = shapes.plane_patches(cells=8)
    base = polygonize(model, 0.04)
    lean = build_render_mesh(model, 0.04 / _diagonal(model))

    def boundary(mesh):
        edges, face_edges = mesh_edges(mesh.faces)
        once = edges[np.bincount(face_edges.ravel(), minlength=len(edges)) == 1]
        ends = np.sort(np.round(mesh.vertices[once], 9).view([("x", float), ("y", float), ("z", float)])
                       .reshape(-1, 2), axis=1)
        return set(map(tuple, ends.tolist()))

    assert boundary(lean) == boundary(base) and len(boundary(base)) > 0
    topo = mesh_topology(lean.faces, len(lean.vertices))
    assert topo["nonmanifold_edges"] == 0 and topo["winding_consistent"]
    assert len(lean.faces) < len(base.faces) / 4  # planes need few triangles


def test_default_resolution_and_read_only_arrays(disc):
    assert default_render_resolution(disc) == defaults.RENDER_RESOLUTION
    mesh = build_render_mesh(disc, 1 / 20)
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64 and mesh.normals.dtype == np.float64
    assert mesh.vertices.shape == mesh.normals.shape and mesh.faces.shape[1] == 3
    for array in (mesh.vertices, mesh.faces, mesh.normals):
        with pytest.raises(ValueError):
            array[0] = 0
    with pytest.raises(AttributeError):
        mesh.expected_error = 0.0  # frozen


def test_progress_is_monotonic_and_cancel_stops(disc):
    seen = []
    build_render_mesh(disc, 1 / 20, progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and fractions == sorted(fractions)
    assert any("simplif" in m for _, m in seen)
    with pytest.raises(SlimCancelled):
        build_render_mesh(disc, 1 / 20, progress=lambda f, m: f < 0.6)


@pytest.mark.parametrize("resolution", [0, -0.01, 1, 1.5, float("nan"), float("inf"), "fine", True, [0.01]])
def test_bad_resolution_is_a_clear_error(disc, resolution):
    with pytest.raises(SlimInputError, match="fraction of the model's diagonal"):
        build_render_mesh(disc, resolution)


def test_too_fine_resolution_and_bad_input_are_clear_errors(disc):
    with pytest.raises(SlimInputError, match="coarser resolution|far too fine"):
        build_render_mesh(disc, 1e-6)
    with pytest.raises(SlimInputError, match="no nodes"):
        build_render_mesh(SlimModel(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8), np.zeros((0, 20))))
    with pytest.raises(SlimInputError, match="expected a SlimModel"):
        build_render_mesh({"nodes": []})
    for tolerance in (0, -1.0, float("nan"), "x"):
        with pytest.raises(SlimInputError, match="tolerance"):
            build_render_mesh(disc, 1 / 20, tolerance=tolerance)
    assert issubclass(SlimInputError, SlimError)


def test_a_deep_model_is_meshed_from_a_coarser_cut_and_measured_against_its_leaves(monkeypatch):
    """Leaves far finer than the lattice cell stand aside for the coarsest
    cut within CUT_ERROR_CELLS of a cell (here made generous, so this small
    model has one); the reported error is still the mesh's distance from the
    leaves' surface."""
    from slim_addon.core.mesh import render_mesh
    from slim_verify.synthetic import rippled_torus

    import functools

    from slim_addon.core.lod.cut import error_cut

    model = rippled_torus((4, 3), 5)  # rippled: coarse nodes really lie off the leaves' surface
    monkeypatch.setattr(render_mesh, "CUT_ERROR_CELLS", 0.5)
    monkeypatch.setattr(render_mesh, "CUT_RADIUS_CELLS", 4.0)
    monkeypatch.setattr(render_mesh, "error_cut", functools.partial(error_cut, normal_degrees=None))
    mesh = build_render_mesh(model, 1 / 32)
    leaves = int(model.is_leaf.sum())
    assert mesh.stats["leaves"] == leaves and 0 < mesh.stats["field_nodes"] < 0.9 * leaves
    assert mesh.cell_size == pytest.approx(_diagonal(model) / 32)  # the leaves' lattice
    # The reported error is the distance from the leaves' surface, not the cut's.
    dist, covered = render_mesh.measure_error(SlimField(model), mesh.vertices, mesh.faces,
                                              mesh.stats["extension_reach"])
    assert mesh.expected_error == pytest.approx(float(dist[covered & np.isfinite(dist)].max()), rel=1e-12)
