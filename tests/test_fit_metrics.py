"""core/fit/metrics.py on models whose rendered surface is known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slim_addon.core.fit import metrics
from slim_addon.core.model import SlimModel


def plane_model(height=0.0, radius=1.0, centre=(0.0, 0.0, 0.0)):
    """One linear node: the plane z = height (outward +z), in a support of `radius`."""
    k = np.zeros((1, 20))
    k[0, 3] = 1.0
    k[0, 0] = -(height - centre[2]) / radius
    return SlimModel(np.array([centre], float), [radius], [1], k)


def sphere_model(radius=1.0, support=1.5):
    """One quadric node: the sphere |x| = radius (g < 0 inside)."""
    k = np.zeros((1, 20))
    k[0, 4:7] = support / (2 * radius)
    k[0, 0] = -radius / (2 * support)
    return SlimModel(np.zeros((1, 3)), [support], [2], k)


def test_distances_to_a_plane_along_the_normal():
    model = plane_model()
    h = np.array([0.0, 0.001, -0.002, 0.0035, 0.03, -0.05])
    pts = np.c_[np.full(6, 0.2), np.full(6, -0.1), h]
    d = metrics.surface_distances(model, pts, np.tile([0.0, 0.0, 1.0], (6, 1)), tolerance=1e-3)
    # Within 32 tolerances the exact height; beyond, unmatched.
    np.testing.assert_allclose(d[:5], np.abs(h[:5]), atol=1e-12)
    assert math.isinf(d[5])


def test_distances_to_a_sphere_and_outside_the_supports():
    model = sphere_model()
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = rng.uniform(-0.003, 0.003, 200)
    d = metrics.surface_distances(model, n * (1 + h)[:, None], n, tolerance=1e-3)
    np.testing.assert_allclose(d, np.abs(h), atol=1e-12)
    far = metrics.surface_distances(model, np.array([[3.0, 0, 0]]), np.array([[1.0, 0, 0]]), 1e-3)
    assert math.isinf(far[0])


def test_both_sides_sees_a_point_behind_a_fold():
    # A small plate 2 tolerances above a small plane hides the plane's point
    # from outside (the two are farther apart than KAPPA r, so they do not
    # blend); the inside ray still finds it.
    tol = 1e-3
    low, high = plane_model(0.0, 3 * tol), plane_model(2 * tol, 3 * tol, centre=(0.0, 0.0, 2 * tol))
    model = SlimModel(np.r_[low.centers, high.centers], np.r_[low.radii, high.radii], [1, 1],
                      np.r_[low.coeffs, high.coeffs])
    pts, up = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    outside = metrics.surface_distances(model, pts, up, tol, both_sides=False)
    both = metrics.surface_distances(model, pts, up, tol)
    np.testing.assert_allclose(outside, [2 * tol], atol=1e-12)
    np.testing.assert_allclose(both, [0.0], atol=1e-12)


def test_summary_counts_unmatched_points_in_p99():
    d = np.r_[np.linspace(0, 1, 99), np.inf]
    s = metrics.summarize(d)
    assert s["unmatched"] == 1 and s["max"] == 1.0 and s["p99"] == 1.0
    s = metrics.summarize(np.r_[np.linspace(0, 1, 98), np.inf, np.inf])
    assert math.isinf(s["p99"]) and s["max"] == 1.0
    assert metrics.summarize(np.zeros(0))["count"] == 0


def test_invented_surface_measures_the_drawn_plane_against_the_data():
    model = plane_model(0.0, 1.0)
    g = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 61), np.linspace(-0.3, 0.3, 61)), -1).reshape(-1, 2)
    data = np.c_[g, np.zeros(len(g))]
    drawn = metrics.invented_surface(model, data, resolution=96, reach=10.0,
                                     directions=[(0, 0, 1), (0, 0, -1), (1, 1, 1)])
    assert drawn.size > 3 * 1000
    # The plane's disc (radius 1) reaches 0.7 beyond the data's square.
    assert drawn.max() == pytest.approx(1.0 - 0.3, abs=0.05)
    # Pixels over the data are within half a grid diagonal of a data point:
    # about the square's share (0.36 / pi) of the two face-on views.
    on_data = np.mean(drawn <= 0.005 * math.sqrt(2) + 1e-12)
    assert 0.05 < on_data < 0.15
