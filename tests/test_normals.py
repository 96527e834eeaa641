"""core/fit/normals.py: PCA normals, consistent orientation, mesh normals."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.fit.normals import connected_components, estimate_normals, orient_normals
from slim_addon.core.formats.scan_io import normals_from_mesh


def _sphere(n, seed=0, centre=(0.0, 0.0, 0.0), radius=1.0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return np.asarray(centre) + radius * p, p


def _torus(n, seed=0, big=1.0, small=0.3):
    rng = np.random.default_rng(seed)
    t, f = rng.random(n) * 2 * np.pi, rng.random(n) * 2 * np.pi
    ring = np.c_[np.cos(t), np.sin(t), np.zeros(n)]
    normal = np.c_[np.cos(t) * np.cos(f), np.sin(t) * np.cos(f), np.sin(f)]
    return big * ring + small * normal, normal


def test_pca_normals_are_accurate_on_a_sphere():
    p, truth = _sphere(4000)
    n, planarity = estimate_normals(p, k=12)
    cos = np.abs(np.einsum("ij,ij->i", n, truth))
    assert np.percentile(cos, 1) > 0.995
    assert np.median(planarity) > 0.9


@pytest.mark.parametrize("shape", ["sphere", "torus"])
def test_orientation_is_consistent_and_outward(shape):
    p, truth = _sphere(3000) if shape == "sphere" else _torus(6000)
    n, _ = estimate_normals(p)
    rng = np.random.default_rng(1)
    n *= np.where(rng.random(len(n)) < 0.5, -1.0, 1.0)[:, None]  # scramble the signs
    oriented, components = orient_normals(p, n)
    agree = np.einsum("ij,ij->i", oriented, truth)
    assert components == 1
    assert np.mean(agree > 0) > 0.999  # all outward (the seed faces away from the shape)


def test_each_component_is_oriented_on_its_own():
    a, ta = _sphere(1500, seed=2, centre=(-3, 0, 0))
    b, tb = _sphere(1500, seed=3, centre=(3, 0, 0))
    p, truth = np.r_[a, b], np.r_[ta, tb]
    n, _ = estimate_normals(p)
    oriented, components = orient_normals(p, -n)
    assert components == 2
    assert np.mean(np.einsum("ij,ij->i", oriented, truth) > 0) > 0.999


def test_a_flat_patch_faces_up():
    g = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 2, 40)), -1).reshape(-1, 2)
    p = np.c_[g, 0.01 * np.sin(5 * g[:, 0])]
    n, _ = estimate_normals(p)
    oriented, _ = orient_normals(p, n)
    assert np.all(oriented[:, 2] > 0.9)


def test_a_flat_ellipsoid_keeps_both_faces_outward():
    # Semi-axes 1, 1, 0.1: the two faces are ~4 point spacings apart, so
    # some k-NN edges jump across; they run along the normal and are
    # trusted last, and the orientation goes round the rim instead.
    p, _ = _sphere(6000, seed=4)
    p *= np.array([1.0, 1.0, 0.1])
    truth = p / np.array([1.0, 1.0, 0.01])  # gradient of x^2 + y^2 + (z / 0.1)^2
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    n, _ = estimate_normals(p)
    oriented, components = orient_normals(p, n)
    assert components == 1
    assert np.mean(np.einsum("ij,ij->i", oriented, truth) > 0) > 0.99


def test_too_few_points_is_a_clear_error():
    with pytest.raises(SlimInputError, match="at least 3"):
        estimate_normals(np.zeros((2, 3)))


def test_connected_components_labels_by_smallest_member():
    src = np.array([0, 1, 3, 5, 6])
    dst = np.array([1, 2, 4, 6, 7])
    label = connected_components(9, src, dst)
    assert label.tolist() == [0, 0, 0, 3, 3, 5, 5, 5, 8]


def test_mesh_normals_are_area_weighted_and_outward():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2)
    n = normals_from_mesh(mesh.vertices, mesh.faces)
    v = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", n, v)) > 0.99
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
