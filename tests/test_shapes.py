"""Analytic SLIM builders, synthetic scans and the committed sample files."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from slim_verify import shapes
from slim_addon.core.errors import SlimInputError
from slim_addon.core.formats.model_io import load_model
from slim_addon.core.model.polynomial import evaluate

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_models"


def support_points(model, rng, per_node=40):
    u = shapes._unit_ball(rng, model.node_count * per_node).reshape(model.node_count, per_node, 3)
    return u, model.centers[:, None] + model.radii[:, None, None] * u


def global_quadric(shape, x):
    A, b, k = shape.quadric()
    return np.einsum("...i,ij,...j->...", x, A, x) + x @ b + k


@pytest.mark.parametrize("build, shape", [
    (lambda: shapes.sphere((0.5, -1.0, 2.0), 1.7, n_nodes=80), shapes.Sphere((0.5, -1.0, 2.0), 1.7)),
    (lambda: shapes.ellipsoid((1.0, 0.0, -0.5), (2.0, 1.0, 0.6), n_nodes=80),
     shapes.Ellipsoid((1.0, 0.0, -0.5), (2.0, 1.0, 0.6))),
], ids=["sphere", "ellipsoid"])
def test_exact_quadric_nodes_are_the_global_surface_in_every_frame(build, shape):
    model = build()
    u, x = support_points(model, np.random.default_rng(0))
    g = evaluate(model.coeffs[:, None], u)
    f = global_quadric(shape, x)
    ratio = g / f  # positive and constant per node: the same function, same sign
    assert np.all(ratio > 0)
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[:, :1], ratio.shape), rtol=1e-9)
    assert np.all(model.errors < 1e-12)
    np.testing.assert_array_equal(model.degrees, 2)


def test_sphere_zero_sets_lie_on_the_sphere():
    model = shapes.sphere((0.0, 1.0, 0.0), 2.0, n_nodes=50, levels=2)
    u, _ = support_points(model, np.random.default_rng(1))
    proj, ok = shapes._project_to_zero_set(model.coeffs, u, np.arange(model.node_count)[:, None])
    x = model.centers[:, None] + model.radii[:, None, None] * proj
    assert ok.mean() > 0.9
    np.testing.assert_allclose(np.linalg.norm(x[ok] - [0.0, 1.0, 0.0], axis=-1), 2.0, rtol=1e-12)


def test_hierarchy_is_level_ordered_with_children_inside_their_parents():
    for model in (shapes.sphere(n_nodes=200), shapes.ellipsoid(n_nodes=200), shapes.torus(n_nodes=300),
                  shapes.plane_patches(cells=4)):
        levels = model.levels
        assert np.all(np.diff(levels) >= 0)
        kids = np.flatnonzero(model.parents >= 0)
        par = model.parents[kids]
        np.testing.assert_array_equal(levels[par], levels[kids] - 1)
        gap = np.linalg.norm(model.centers[kids] - model.centers[par], axis=1)
        assert np.all(gap < model.radii[par]), model.metadata["source"]["shape"]
        counts = np.bincount(levels)
        assert np.all(np.diff(counts) > 0) and levels.max() >= 2
        assert np.all(model.radii[kids] <= model.radii[par])


@pytest.mark.parametrize("build, shape", [
    (lambda: shapes.sphere(n_nodes=200), shapes.Sphere()),
    (lambda: shapes.ellipsoid(n_nodes=200), shapes.Ellipsoid()),
    (lambda: shapes.torus(n_nodes=400), shapes.Torus()),
    (lambda: shapes.plane_patches(cells=4), shapes.PlanePatches()),
], ids=["sphere", "ellipsoid", "torus", "planes"])
def test_leaves_cover_the_whole_surface(build, shape):
    model = build()
    points, _ = shape.sample(3000, np.random.default_rng(2))
    leaf = model.is_leaf
    rho = np.linalg.norm(points[:, None] - model.centers[leaf][None], axis=-1) / model.radii[leaf]
    assert rho.min(axis=1).max() < 0.75  # every point well inside some leaf support


def test_torus_error_is_measured_and_shrinks_with_depth():
    model = shapes.torus(n_nodes=800, levels=2)
    levels = model.levels
    leaf = model.is_leaf
    assert np.all(leaf == (levels == 2))
    # Documented in docs/FORMAT.md / the report: leaves within 0.02 (R = 1, a = 0.4).
    assert model.errors[leaf].max() < 0.02
    means = [model.errors[levels == lv].mean() for lv in range(3)]
    assert means[2] < 0.5 * means[1] and means[2] < 0.5 * means[0]
    # Zero-set points of the leaves really are within their error of the torus.
    rng = np.random.default_rng(3)
    u, _ = support_points(model, rng, per_node=16)
    proj, ok = shapes._project_to_zero_set(model.coeffs, u, np.arange(model.node_count)[:, None])
    ok &= (np.linalg.norm(proj, axis=-1) <= 1) & leaf[:, None]
    x = model.centers[:, None] + model.radii[:, None, None] * proj
    dist = shapes.Torus().distance(x)
    bound = np.broadcast_to(model.errors[:, None], dist.shape)
    assert ok.sum() > 5000
    assert np.all(dist[ok] <= bound[ok] * 1.1 + 1e-9)
    # A fresh measurement with other samples agrees.
    again = shapes.node_errors(model, shapes.Torus(), samples=48, rounds=4, seed=9)
    np.testing.assert_allclose(again[leaf], model.errors[leaf], rtol=0.1)


def test_plane_patches_are_exact_degree_one_quadtrees():
    shape = shapes.PlanePatches()
    model = shapes.plane_patches(cells=8)
    np.testing.assert_array_equal(model.degrees, 1)
    assert int(model.is_leaf.sum()) == 3 * 64 and model.node_count == 3 * (1 + 4 + 16 + 64)
    offsets, _ = model.children_csr()
    kids = np.diff(offsets)
    assert set(kids[~model.is_leaf]) == {4}
    # Each centre lies on a patch whose plane is the node's zero set.
    dist = np.linalg.norm(shape.closest_point(model.centers) - model.centers, axis=1)
    assert dist.max() < 1e-12
    normals = model.coeffs[:, 1:4]
    assert np.all(np.isclose(np.abs(normals @ shape.n.T), 1.0).any(axis=1))
    inner = model.is_leaf & (model.errors < 1e-12)
    assert inner.sum() > 0.3 * model.is_leaf.sum()  # leaves away from patch borders are exact
    with pytest.raises(SlimInputError, match="power of two"):
        shapes.plane_patches(cells=6)


@pytest.mark.parametrize("shape", [shapes.Ellipsoid((0.2, 0.0, 0.1), (1.3, 0.8, 0.4)), shapes.Torus(),
                                   shapes.PlanePatches()], ids=["ellipsoid", "torus", "planes"])
def test_closest_point_beats_a_dense_surface_sample(shape):
    rng = np.random.default_rng(4)
    x = rng.uniform(-1.5, 1.5, (60, 3))
    p = shape.closest_point(x)
    d = np.linalg.norm(x - p, axis=1)
    dense, _ = shape.sample(60000, np.random.default_rng(5))
    brute = np.min(np.linalg.norm(x[:, None] - dense[None], axis=-1), axis=1)
    assert np.all(d <= brute + 1e-9)
    assert np.all(brute - d < 0.05)
    np.testing.assert_allclose(shape.closest_point(p), p, atol=1e-9)


@pytest.mark.parametrize("shape", [shapes.Sphere(), shapes.Ellipsoid(), shapes.Torus(), shapes.Blob(),
                                   shapes.PlanePatches()], ids=lambda s: s.name)
def test_scans_are_deterministic_unit_normals_with_the_asked_noise(shape):
    points, normals = shapes.sample_scan(shape, 20000, noise=0.01, seed=11)
    again, _ = shapes.sample_scan(shape, 20000, noise=0.01, seed=11)
    other, _ = shapes.sample_scan(shape, 20000, noise=0.01, seed=12)
    np.testing.assert_array_equal(points, again)
    assert not np.array_equal(points, other)
    assert points.shape == normals.shape == (20000, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-12)
    clean, clean_normals = shapes.sample_scan(shape, 20000, noise=0.0, seed=11)
    np.testing.assert_array_equal(clean_normals, normals)
    offset = points - clean
    assert np.std(offset) == pytest.approx(0.01, rel=0.03)


def test_torus_scan_is_uniform_by_area():
    torus = shapes.Torus(major=1.0, minor=0.4)
    points, normals = shapes.sample_scan(torus, 40000, seed=1)
    assert torus.distance(points).max() < 1e-12
    outer = np.mean(np.hypot(points[:, 0], points[:, 1]) > 1.0)
    expect = (math.pi + 2 * 0.4) / (2 * math.pi)  # area share of the outer half of the tube
    assert abs(outer - expect) < 4 * math.sqrt(expect * (1 - expect) / 40000)
    np.testing.assert_allclose(normals, torus.normal_at(points), atol=1e-12)


def test_blob_scan_normals_and_area_density():
    blob = shapes.Blob(center=(0.1, 0.2, 0.3), scale=1.5)
    points, normals = shapes.sample_scan(blob, 30000, seed=2)

    def implicit(x):
        y = (x - blob.c) / blob.scale
        r = np.linalg.norm(y, axis=-1)
        return r - blob._rho(y / r[..., None])

    assert np.abs(implicit(points)).max() < 1e-12
    h = 1e-6
    grad = np.stack([(implicit(points + h * e) - implicit(points - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(grad - normals, axis=1)) < 1e-6
    # Area share of the upper half against a fine lat-long triangulation.
    theta, phi = np.meshgrid(np.linspace(0, math.pi, 301), np.linspace(0, 2 * math.pi, 601), indexing="ij")
    s = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
    v = blob._rho(s)[..., None] * s
    a, b, c, d = v[:-1, :-1], v[1:, :-1], v[1:, 1:], v[:-1, 1:]
    area = 0.5 * (np.linalg.norm(np.cross(b - a, c - a), axis=-1) + np.linalg.norm(np.cross(c - a, d - a), axis=-1))
    upper = area[: 150].sum() / area.sum()
    got = np.mean(points[:, 2] > blob.c[2])
    assert abs(got - upper) < 4 * math.sqrt(upper * (1 - upper) / 30000) + 2e-3
    dens = blob._surface_frame(shapes._unit(np.random.default_rng(0).standard_normal((200000, 3))))[2]
    assert dens.max() < 2.5  # the rejection bound Blob.sample relies on


def test_bad_parameters_are_clear_input_errors():
    with pytest.raises(SlimInputError, match="radius"):
        shapes.sphere(radius=-1)
    with pytest.raises(SlimInputError, match="axes"):
        shapes.ellipsoid(axes=(1, 0, 1))
    with pytest.raises(SlimInputError, match="minor radius"):
        shapes.torus(major=1, minor=2)
    with pytest.raises(SlimInputError, match="n_nodes"):
        shapes.sphere(n_nodes=3)
    with pytest.raises(SlimInputError, match="levels"):
        shapes.torus(levels=0)
    with pytest.raises(SlimInputError, match="noise"):
        shapes.sample_scan(shapes.Sphere(), 10, noise=float("nan"))
    with pytest.raises(SlimInputError, match="center"):
        shapes.Sphere(center=(0, 0))
    with pytest.raises(SlimInputError, match="parallel"):
        shapes.PlanePatches([((0, 0, 0), (1, 0, 0), (2, 0, 0))])


# ------------------------------------------------------------ committed samples
def _make_samples():
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_regeneration_reproduces_the_committed_samples(tmp_path):
    make = _make_samples()
    written = make.generate(tmp_path)
    names = sorted(p.name for p in written)
    committed = sorted(p.name for p in SAMPLES.iterdir() if p.suffix in (".slim", ".slim2t", ".ply"))
    assert names == committed
    for path in written:
        old = SAMPLES / path.name
        if path.suffix == ".ply":
            (p_new, n_new), (p_old, n_old) = make.read_point_ply(path), make.read_point_ply(old)
            np.testing.assert_allclose(p_new, p_old, rtol=0, atol=1e-6)
            np.testing.assert_allclose(n_new, n_old, rtol=0, atol=1e-6)
            continue
        new, old_model = load_model(path), load_model(old)
        # Bit-identical on this machine; other BLAS builds may differ in the last bits.
        for name in ("centers", "radii", "coeffs", "errors"):
            np.testing.assert_allclose(getattr(new, name), getattr(old_model, name), rtol=1e-9, atol=1e-12,
                                       err_msg=f"{path.name}: {name}")
        np.testing.assert_array_equal(new.degrees, old_model.degrees)
        np.testing.assert_array_equal(new.parents, old_model.parents)
        assert new.metadata == old_model.metadata and new.oriented == old_model.oriented


def test_sample_folder_is_small_and_every_model_is_valid():
    total = sum(p.stat().st_size for p in SAMPLES.iterdir() if p.is_file())
    assert total < 3_000_000, total
    for path in sorted(SAMPLES.glob("*.slim*")):
        model = load_model(path)
        assert model.node_count > 100 and model.levels.max() >= 2, path.name
    make = _make_samples()
    for name in ("torus_scan.ply", "blob_scan.ply"):
        points, normals = make.read_point_ply(SAMPLES / name)
        assert 20000 <= len(points) <= 40000
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
