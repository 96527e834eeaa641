"""Sparse marching-tetrahedra polygonizer (core/mesh/polygonize.py) and mesh
writing (core/formats/mesh_io.py)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from slim_verify import shapes
from slim_addon.core.errors import SlimCancelled, SlimInputError
from slim_addon.core.mesh.field import SlimField
from slim_addon.core.formats.mesh_io import write_mesh
from slim_addon.core.model import SlimModel
from slim_addon.core.mesh.lattice import TET_CORNERS
from slim_addon.core.mesh.polygonize import mesh_topology, polygonize, zero_set_distance
from slim_addon.core.model.polynomial import monomial_basis

MINOR = 0.4


def quadric_torus(n_nodes: int, minor: float = MINOR) -> SlimModel:
    """A one-level torus SLIM of n_nodes local quadrics, each the weighted
    least-squares fit of the torus function over its support (the same fit
    as shapes.torus, without its slow per-node error measurement)."""
    shape = shapes.Torus(major=1.0, minor=minor)
    centers = shape.lattice(n_nodes)
    radii = 1.5 * shapes.kth_neighbour_distance(centers, 6)
    u = np.random.default_rng(7).normal(size=(400, 3))
    u *= (np.random.default_rng(8).uniform(size=400) ** (1 / 3) / np.linalg.norm(u, axis=1))[:, None]
    basis = monomial_basis(u)[:, :10]
    target = shape.function(centers[:, None, :] + radii[:, None, None] * u[None]) / radii[:, None]
    w = 1.0 / (1.0 + (target / 0.2) ** 2)
    lhs = np.einsum("ns,sa,sb->nab", w, basis, basis)
    rhs = np.einsum("ns,sa,ns->na", w, basis, target)
    coeffs = np.zeros((len(centers), 20))
    coeffs[:, :10] = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return SlimModel(centers, radii, np.full(len(centers), 2, np.int8), coeffs).validate()


@pytest.fixture(scope="module")
def fine_torus() -> SlimModel:
    return quadric_torus(2400)


@pytest.fixture(scope="module")
def coarse_torus() -> SlimModel:
    return quadric_torus(800)


def _check_clean_closed_mesh(mesh, euler: int):
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.euler_number == euler
    topo = mesh.topology()
    assert topo["watertight"] and topo["winding_consistent"] and topo["components"] == 1
    assert topo["euler_number"] == euler and topo["nonmanifold_edges"] == 0
    # No duplicate vertices, no degenerate faces, every vertex used.
    assert len(np.unique(mesh.vertices, axis=0)) == len(mesh.vertices)
    assert len(np.unique(np.sort(mesh.faces, axis=1), axis=0)) == len(mesh.faces)
    assert np.array_equal(np.unique(mesh.faces), np.arange(len(mesh.vertices)))
    assert tm.area_faces.min() > 1e-6 * mesh.cell_size ** 2
    # Outward winding: the faces agree with the implicit normals at their corners.
    face_n = tm.face_normals
    agree = np.einsum("fj,fkj->fk", face_n, mesh.normals[mesh.faces])
    assert agree.min() > 0
    assert tm.volume > 0
    return tm


def test_kuhn_tetrahedra_tile_the_cube_with_positive_orientation():
    bits = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], dtype=float)
    vols = []
    for tet in TET_CORNERS:
        p = bits[tet]
        vols.append(np.linalg.det(p[1:] - p[0]) / 6)
    assert np.allclose(vols, 1 / 6) and np.isclose(sum(vols), 1.0)


def test_sphere_is_watertight_and_on_the_true_surface():
    radius = 1.0
    model = shapes.sphere(radius=radius, n_nodes=320)
    mesh = polygonize(model, 0.05)
    tm = _check_clean_closed_mesh(mesh, euler=2)
    dist = np.abs(np.linalg.norm(mesh.vertices, axis=1) - radius)
    assert dist.max() <= 1e-3 * radius
    assert np.allclose(mesh.normals, mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True), atol=1e-6)
    assert abs(tm.volume - 4 / 3 * np.pi) < 0.01 * 4 / 3 * np.pi
    # Sparse: lattice points only near the surface, far fewer than a dense grid.
    lo, hi = SlimField(model).bounds()
    dense = np.prod(np.ceil((hi - lo) / mesh.cell_size) + 1)
    assert mesh.stats["lattice_points"] < 0.25 * dense


def test_torus_of_fitted_quadrics_is_watertight_genus_one_and_accurate(fine_torus):
    field = SlimField(fine_torus)
    mesh = polygonize(field, 0.04)
    _check_clean_closed_mesh(mesh, euler=0)
    true = shapes.Torus(major=1.0, minor=MINOR)
    assert true.distance(mesh.vertices).max() <= 1e-3 * MINOR
    assert zero_set_distance(field, mesh.vertices).max() < 1e-9
    assert np.nanmax(zero_set_distance(field, mesh.vertices, along_gradient=True)) < 1e-9


def test_cells_larger_than_the_support_shell_still_close_the_surface(fine_torus):
    # Lattice corners deep inside the tube lie outside every support; they
    # take the side of the nearest support, so no cell there is dropped.
    mesh = polygonize(fine_torus, 0.15)
    assert mesh.stats["uncovered_lattice_points"] > 0
    _check_clean_closed_mesh(mesh, euler=0)


def test_adaptive_refinement_reduces_the_chordal_error_and_stays_watertight(coarse_torus):
    field = SlimField(coarse_torus)
    coarse = polygonize(field, 0.1)
    fine = polygonize(field, 0.1, adaptive=True, tolerance=1e-3)
    _check_clean_closed_mesh(fine, euler=0)

    def chord_error(mesh):
        return zero_set_distance(field, mesh.vertices[mesh.faces].mean(axis=1)).max()

    assert fine.stats["refine_rounds"] >= 1
    assert chord_error(fine) < 0.25 * chord_error(coarse)
    assert zero_set_distance(field, fine.vertices).max() < 1e-9


def test_open_surface_gets_a_boundary_instead_of_closing_at_the_supports():
    shape = shapes.PlanePatches()
    model = shapes.plane_patches(cells=8)
    mesh = polygonize(model, 0.04)
    topo = mesh.topology()
    assert not topo["watertight"] and topo["boundary_edges"] > 0
    assert topo["nonmanifold_edges"] == 0 and topo["winding_consistent"]
    # Every vertex lies on a patch's plane (which the nodes continue to the
    # edge of their supports): nothing spurious where the supports end.
    on_plane = [np.abs((mesh.vertices - o) @ n) for o, n in zip(shape.o, shape.n)]
    assert np.min(on_plane, axis=0).max() < 1e-6
    assert shape.distance(mesh.vertices).max() < max(model.radii)
    # The extension past the supports is bounded: no vertex beyond its reach.
    gap = np.linalg.norm(mesh.vertices[:, None] - model.centers[None], axis=2) - model.radii[None]
    assert 0 < mesh.stats["extension_reach"] <= 0.04
    assert gap.min(axis=1).max() < mesh.stats["extension_reach"]


def test_extension_past_the_supports_is_continuous_with_exact_gradients(coarse_torus):
    field = SlimField(coarse_torus)
    reach = 0.05
    rng = np.random.default_rng(3)
    node = rng.integers(0, len(field.centers), 3000)
    out = rng.normal(size=(3000, 3))
    out /= np.linalg.norm(out, axis=1)[:, None]
    # Pairs of points just inside / just outside a node's sphere; keep those
    # where the outer one is outside every support (on the union boundary).
    r = field.radii[node, None]
    inner = field.centers[node] + out * r * (1 - 1e-9)
    outer = field.centers[node] + out * r * (1 + 1e-9)
    boundary = ~field.evaluate(outer).covered
    assert boundary.sum() > 50
    f_in = field.value(inner[boundary])
    e_out = field.evaluate_extended(outer[boundary], reach).value
    assert np.abs(f_in - e_out).max() < 1e-6 * r.max()
    # Inside the gaps: finite, NaN beyond the reach, gradient = finite differences.
    x = field.centers[node] + out * (r + reach * rng.uniform(0.05, 0.95, (3000, 1)))
    s = field.evaluate_extended(x, reach, with_gradient=True)
    gap = ~s.covered
    assert gap.sum() > 50 and np.all(np.isfinite(s.value[gap]))
    eps = 1e-7
    numeric = np.stack([(field.evaluate_extended(x[gap] + eps * e, reach).value
                         - field.evaluate_extended(x[gap] - eps * e, reach).value) / (2 * eps) for e in np.eye(3)], 1)
    assert np.abs(numeric - s.gradient[gap]).max() < 1e-5
    # Defined exactly within the reach of some support.
    far = field.centers[node] + out * (r + 2 * reach * rng.uniform(size=(3000, 1)))
    nearest_gap = (np.linalg.norm(far[:, None] - field.centers[None], axis=2) - field.radii[None]).min(axis=1)
    defined = np.isfinite(field.evaluate_extended(far, reach).value)
    assert np.array_equal(defined, nearest_gap < reach) and 0 < defined.sum() < len(far)


def test_unoriented_model_is_oriented_before_meshing():
    model = shapes.sphere(n_nodes=320)
    flips = np.random.default_rng(5).choice([-1.0, 1.0], model.node_count)
    scrambled = model.copy()
    scrambled.coeffs = scrambled.coeffs * flips[:, None]
    scrambled.oriented = False
    mesh = polygonize(scrambled, 0.08)
    _check_clean_closed_mesh(mesh, euler=2)


def test_progress_is_reported_and_cancellation_stops_the_job():
    model = shapes.sphere(n_nodes=80, levels=1)
    seen = []
    polygonize(model, 0.1, progress=lambda f, msg: seen.append((f, msg)))
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:]))
    assert all(isinstance(m, str) and m for _, m in seen)
    with pytest.raises(SlimCancelled):
        polygonize(model, 0.1, progress=lambda f, msg: f < 0.3)

    def raise_cancel(fraction, message):
        if fraction > 0.5:
            raise SlimCancelled("user pressed escape")
    with pytest.raises(SlimCancelled, match="escape"):
        polygonize(model, 0.1, progress=raise_cancel)


def test_relative_resolution_is_a_fraction_of_the_diagonal():
    model = shapes.sphere(n_nodes=80, levels=1)
    lo, hi = SlimField(model).bounds()
    mesh = polygonize(model, 0.02, relative=True)
    assert np.isclose(mesh.cell_size, 0.02 * np.linalg.norm(hi - lo))


@pytest.mark.parametrize("kwargs, message", [
    ({"resolution": 0.0}, "resolution"),
    ({"resolution": float("nan")}, "resolution"),
    ({"resolution": "fine"}, "resolution"),
    ({"resolution": 1.5, "relative": True}, "fraction"),
    ({"resolution": 0.001, "max_lattice_points": 1000}, "coarser"),
    ({"resolution": 0.1, "adaptive": True, "tolerance": -1.0}, "tolerance"),
])
def test_bad_options_are_refused_clearly(kwargs, message):
    model = shapes.sphere(n_nodes=80, levels=1)
    with pytest.raises(SlimInputError, match=message):
        polygonize(model, **kwargs)


def test_absurdly_fine_resolution_is_refused_up_front():
    # Without the up-front estimate the flood fill would crawl towards the
    # lattice budget wave by wave (hours); the estimate refuses it at once.
    model = shapes.sphere(n_nodes=80, levels=1)
    with pytest.raises(SlimInputError, match="needs about .* coarser resolution"):
        polygonize(model, 1e-6, relative=True)


def test_bad_models_are_refused_clearly():
    with pytest.raises(SlimInputError, match="SlimModel"):
        polygonize("sphere.slim", 0.1)
    # A plane whose zero set lies outside its own support: no surface at all.
    coeffs = np.zeros((1, 20))
    coeffs[0, 0], coeffs[0, 1] = 5.0, 1.0
    lonely = SlimModel(np.zeros((1, 3)), np.ones(1), np.ones(1, np.int8), coeffs)
    with pytest.raises(SlimInputError, match="zero set"):
        polygonize(lonely, 0.1)
    empty = SlimModel(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8), np.zeros((0, 20)))
    with pytest.raises(SlimInputError, match="no nodes"):
        polygonize(empty, 0.1)


def test_mesh_topology_agrees_with_trimesh():
    box = trimesh.creation.box()
    topo = mesh_topology(box.faces, len(box.vertices))
    assert topo["watertight"] and topo["winding_consistent"] and topo["euler_number"] == 2
    holed = mesh_topology(box.faces[1:], len(box.vertices))
    assert not holed["watertight"] and holed["boundary_edges"] == 3
    flipped = box.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not mesh_topology(flipped, len(box.vertices))["winding_consistent"]
    two = np.concatenate([box.faces, box.faces + len(box.vertices)])
    assert mesh_topology(two, 2 * len(box.vertices))["components"] == 2


@pytest.mark.parametrize("ext", [".ply", ".obj"])
def test_meshes_are_written_with_normals_and_read_back(tmp_path, ext):
    mesh = polygonize(shapes.sphere(n_nodes=80, levels=1), 0.15)
    path = tmp_path / f"sphere{ext}"
    write_mesh(path, mesh.vertices, mesh.faces, mesh.normals)
    back = trimesh.load(path, process=False)
    assert back.is_watertight
    assert np.allclose(back.vertices, mesh.vertices, atol=1e-6)
    assert np.array_equal(back.faces, mesh.faces)
    assert np.allclose(back.vertex_normals, mesh.normals, atol=1e-5)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left


def test_bad_mesh_writes_fail_clearly_and_leave_the_old_file(tmp_path):
    path = tmp_path / "old.ply"
    path.write_bytes(b"previous")
    v = np.zeros((3, 3))
    with pytest.raises(SlimInputError, match="extension"):
        write_mesh(tmp_path / "mesh.stl", v, np.array([[0, 1, 2]]))
    with pytest.raises(SlimInputError, match="index"):
        write_mesh(path, v, np.array([[0, 1, 3]]))
    with pytest.raises(SlimInputError, match="finite"):
        write_mesh(path, np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
    with pytest.raises(SlimInputError, match="normals"):
        write_mesh(path, v, np.array([[0, 1, 2]]), normals=np.zeros((2, 3)))
    with pytest.raises(SlimInputError, match="folder"):
        write_mesh(tmp_path / "missing" / "mesh.ply", v, np.array([[0, 1, 2]]))
    assert path.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.ply"]


def test_pieces_lying_wholly_on_the_extension_are_left_out(coarse_torus):
    from slim_addon.core.mesh.polygonize import _drop_extension_only_components

    field = SlimField(coarse_torus)
    c, r = field.centers[0], field.radii[0]
    far = np.array([0.0, 0.0, 5.0])  # no support near: the torus lies in z = +-0.4
    vertices = np.array([c, c + [0.01 * r, 0, 0], c + [0, 0.01 * r, 0], far, far + [0.1, 0, 0], far + [0, 0.1, 0],
                         far + [0, 0, 0.1]])
    faces = np.array([[3, 4, 5], [0, 1, 2], [3, 5, 6]])
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    v, n, f, dropped = _drop_extension_only_components(field, vertices, normals, faces)
    assert dropped == 1
    assert np.array_equal(v, vertices[:3]) and np.array_equal(f, [[0, 1, 2]]) and len(n) == 3
