"""The polygonizer's global partition-of-unity function (core/mesh/field.py)."""

from __future__ import annotations

import numpy as np
import pytest

from slim_verify import shapes
from slim_addon.core.errors import SlimInputError
from slim_addon.core.mesh.field import SlimField, SupportIndex, local_distance
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import evaluate, gradient


def random_cubic_model(n=60, seed=3) -> SlimModel:
    """Overlapping nodes of mixed degree with random coefficients (a field
    with no particular shape, for derivative checks)."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-1, 1, (n, 3))
    radii = rng.uniform(0.4, 0.9, n)
    degrees = rng.integers(1, 4, n).astype(np.int8)
    coeffs = rng.normal(size=(n, 20))
    for d, m in ((1, 4), (2, 10)):
        coeffs[degrees == d, m:] = 0
    return SlimModel(centers, radii, degrees, coeffs).validate()


def test_support_index_finds_exactly_the_containing_supports():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-2, 2, (300, 3))
    radii = np.exp(rng.uniform(np.log(0.05), np.log(1.5), 300))  # several radius bands
    index = SupportIndex(centers, radii)
    points = rng.uniform(-3, 3, (2000, 3))
    pi, ni = index.pairs(points)
    got = set(zip(pi.tolist(), ni.tolist()))
    d2 = ((points[:, None, :] - centers[None]) ** 2).sum(-1)
    want = set(zip(*np.nonzero(d2 < radii[None] ** 2)))
    assert got == {(int(a), int(b)) for a, b in want}
    assert len(pi) == len(got)  # no pair twice


@pytest.mark.parametrize("dims", [(40, 30, 20), (2 ** 21, 2 ** 21, 2 ** 20)])  # packed keys; argsort
def test_listed_cells_are_every_cell_of_every_box_sorted_by_key_then_node(dims):
    from slim_addon.core.mesh.field import _listed_cells

    rng = np.random.default_rng(4)
    first = rng.integers(0, 15, (200, 3))
    last = first + rng.integers(0, 3, (200, 3))  # boxes of 1 to 3 cells a side
    nodes = np.sort(rng.choice(10_000, 200, replace=False))
    dims = np.array(dims, dtype=np.int64)
    keys, owner = _listed_cells(first, last, dims, nodes)
    want = sorted((int(i + dims[0] * (j + dims[1] * k)), int(node))
                  for node, lo, hi in zip(nodes, first, last)
                  for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1) for k in range(lo[2], hi[2] + 1))
    assert list(zip(keys.tolist(), owner.tolist())) == want


def test_one_inflated_index_serves_every_smaller_reach():
    """The extension's pairs for a reach are those within it, whether the
    inflated index was built for it or for a larger reach first."""
    model = random_cubic_model(80, seed=3)
    rng = np.random.default_rng(5)
    points = rng.uniform(-4, 4, (3000, 3))
    d = np.linalg.norm(points[:, None, :] - model.centers[None], axis=2)
    for order in ((0.1, 0.4), (0.4, 0.1)):
        fld = SlimField(model, nodes=np.arange(model.node_count))
        for reach in order:
            pi, ni = fld._pairs_within(points, reach)
            want = set(zip(*np.nonzero(d < model.radii[None] + reach)))
            assert set(zip(pi.tolist(), ni.tolist())) == {(int(a), int(b)) for a, b in want}
            assert len(pi) == len(want)


def test_local_distance_is_first_order_distance_near_zero_set_and_bounded():
    rng = np.random.default_rng(1)
    k = rng.normal(size=(500, 20))
    u = rng.uniform(-0.6, 0.6, (500, 3))
    d, grad = local_distance(k, u, with_gradient=True)
    g, G = evaluate(k, u), gradient(k, u)
    assert np.all(np.abs(d) <= 1.0)
    taubin = g / np.linalg.norm(G, axis=1)
    near = np.abs(taubin) < 1e-3
    ratio = d[near] / taubin[near]
    assert np.allclose(ratio, 1.0, atol=1e-5)
    # Gradient against central differences.
    eps = 1e-6
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = eps
        fd = (local_distance(k, u + step)[0] - local_distance(k, u - step)[0]) / (2 * eps)
        assert np.allclose(grad[:, axis], fd, rtol=1e-4, atol=1e-6)


def test_field_gradient_matches_finite_differences():
    model = random_cubic_model()
    field = SlimField(model)
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (400, 3))
    s = field.evaluate(x, with_gradient=True)
    ok = s.covered
    assert ok.sum() > 300
    eps = 1e-6
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = eps
        fd = (field.value(x + step) - field.value(x - step)) / (2 * eps)
        good = ok & np.isfinite(fd)
        assert np.allclose(s.gradient[good, axis], fd[good], rtol=1e-4, atol=1e-5)


def test_exact_sphere_nodes_blend_to_the_exact_sphere():
    model = shapes.sphere(radius=1.3, n_nodes=320)
    field = SlimField(model)
    rng = np.random.default_rng(4)
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    s = field.evaluate(1.3 * dirs, with_gradient=True)
    assert s.covered.all()
    assert np.max(np.abs(s.value)) < 1e-12
    # A signed distance to first order: unit gradient along the outer normal.
    assert np.allclose(s.gradient, dirs, atol=1e-9)
    inside = field.value(1.2 * dirs)
    outside = field.value(1.4 * dirs)
    assert np.all(inside < 0) and np.all(outside > 0)
    assert np.allclose(inside, -0.1, atol=0.01) and np.allclose(outside, 0.1, atol=0.01)


def test_outside_all_supports_is_undefined_not_a_background_value():
    model = shapes.sphere(n_nodes=80, levels=1)
    field = SlimField(model)
    far = np.array([[5.0, 0, 0], [0, 0, 0]])  # beyond every support; the centre is not covered by leaves
    s = field.evaluate(far, with_gradient=True)
    assert not s.covered[0]
    assert np.isnan(s.value[0]) and np.all(np.isnan(s.gradient[0]))
    lo, hi = field.bounds()
    assert np.all(lo < -1) and np.all(hi > 1)


def test_field_uses_the_leaves_and_signs_flip_nodes():
    model = shapes.sphere(n_nodes=80, levels=2)
    field = SlimField(model)
    assert np.array_equal(field.nodes, model.leaf_indices())
    flipped = SlimField(model, signs=-np.ones(model.node_count))
    x = np.array([[0.0, 0.0, 1.1], [0.0, 0.9, 0.0]])
    assert np.allclose(flipped.value(x), -field.value(x))


def test_bad_input_is_refused_clearly():
    model = shapes.sphere(n_nodes=80, levels=1)
    unoriented = model.copy()
    unoriented.oriented = False
    with pytest.raises(SlimInputError, match="not oriented"):
        SlimField(unoriented)
    with pytest.raises(SlimInputError, match="signs"):
        SlimField(model, signs=np.ones(3))
    with pytest.raises(SlimInputError, match="no nodes"):
        SlimField(model.subset(np.zeros(model.node_count, dtype=bool)))
