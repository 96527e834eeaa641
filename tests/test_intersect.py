"""Per-node ray/primitive roots (core/render/intersect.py, RENDERING.md steps 1-5)."""

from decimal import Decimal, getcontext

import numpy as np
import pytest

from slim_addon.core.render import intersect as ix
from slim_addon.core.model.polynomial import evaluate, gradient, ray_polynomial

getcontext().prec = 60


def poly_from_roots(scale, roots):
    """(p0, p1, p2, p3) of scale * prod(s - root)."""
    c = np.poly(roots)[::-1] * scale  # ascending powers
    out = np.zeros(4)
    out[:len(c)] = c
    return out


def exact_quadratic_roots(p0, p1, p2):
    a, b, c = (Decimal(float(v)) for v in (p2, p1, p0))
    disc = b * b - 4 * a * c
    sq = disc.sqrt()
    return sorted(float(x) for x in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)))


# ---------------------------------------------------------------- quadratics
def test_stable_quadratic_keeps_both_roots_accurate_when_they_differ_by_1e12():
    a, b, c = 1.0, -(1e-6 + 1e6), 1.0  # roots 1e-6 and 1e6
    r1, r2 = ix.stable_quadratic(np.array([a]), np.array([b]), np.array([c]))
    roots = sorted([r1[0], r2[0]])
    assert roots[0] == pytest.approx(1e-6, rel=1e-15)
    assert roots[1] == pytest.approx(1e6, rel=1e-15)


def test_quadratic_roots_match_60_digit_arithmetic():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(2000, 4))
    p[:, 3] = 0
    h = np.ones(2000)
    roots = ix.solve_ray_roots(p, h)
    checked = 0
    for row, got in zip(p, roots):
        disc = row[1] ** 2 - 4 * row[2] * row[0]
        if disc < 1e-6:
            continue
        want = [x for x in exact_quadratic_roots(*row[:3]) if abs(x) <= 1 - 1e-9]
        have = got[~np.isnan(got)]
        assert len(have) == len(want)
        np.testing.assert_allclose(have, want, rtol=4e-16 * 8, atol=1e-300)
        checked += 1
    assert checked > 500


def test_negative_discriminant_gives_no_root():
    p = np.array([[1.0, 0.0, 1.0, 0.0]])  # s^2 + 1
    assert np.isnan(ix.solve_ray_roots(p, np.ones(1))).all()


def test_tangent_double_root_is_found():
    # s^2 - 2 a s + a^2 = (s - a)^2, exactly representable: disc == 0.
    a = 0.25
    p = np.array([[a * a, -2 * a, 1.0, 0.0]])
    roots = ix.solve_ray_roots(p, np.ones(1))[0]
    have = roots[~np.isnan(roots)]
    assert len(have) >= 1 and np.all(have == a)


# --------------------------------------------------------- planes, linear
def test_plane_root_is_exact_and_parallel_ray_has_none():
    p = np.array([[0.3, 2.0, 0.0, 0.0],   # linear
                  [0.3, 0.0, 0.0, 0.0],   # parallel to the plane (p1 = 0)
                  [0.0, 0.0, 0.0, 0.0]])  # degenerate row
    roots = ix.solve_ray_roots(p, np.ones(3))
    assert roots[0, 0] == -0.15 and np.isnan(roots[0, 1:]).all()
    assert np.isnan(roots[1:]).all()


def test_nearly_planar_quadric_root_matches_exact_arithmetic():
    # quadratic part 1e-8 of the linear part: the naive formula loses ~8 digits
    rng = np.random.default_rng(7)
    for _ in range(200):
        p1 = rng.uniform(0.5, 2.0) * rng.choice([-1, 1])
        p0 = rng.uniform(-0.5, 0.5)
        p2 = 1e-8 * abs(p1) * rng.choice([-1, 1])
        got = ix.solve_ray_roots(np.array([[p0, p1, p2, 0.0]]), np.ones(1))[0]
        have = got[~np.isnan(got)]
        want = [x for x in exact_quadratic_roots(p0, p1, p2) if abs(x) <= 1]
        assert len(have) == 1 and len(want) == 1
        assert have[0] == pytest.approx(want[0], rel=1e-15, abs=1e-17)


# ------------------------------------------------------------------ cubics
def test_cubic_with_three_roots_inside_the_support_finds_all_three():
    rng = np.random.default_rng(3)
    for _ in range(300):
        h = rng.uniform(0.3, 1.0)
        want = np.sort(rng.uniform(-h, h, 3))
        if np.min(np.diff(want)) < 1e-3 * h:
            continue
        p = poly_from_roots(rng.uniform(0.2, 5) * rng.choice([-1, 1]), want)
        got = ix.solve_ray_roots(p[None], np.array([h]))[0]
        # forward error bound: a few ulps of the evaluation over |p'(root)|
        powers = np.abs(want)[:, None] ** np.arange(4)
        cond = (powers @ np.abs(p)) / np.abs(ix.poly_slope(p, want))
        assert np.all(np.abs(got - want) <= 8 * np.finfo(float).eps * cond + 1e-16)


def test_cubic_roots_match_numpy_roots_on_random_cubics():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(3000, 4))
    h = rng.uniform(0.2, 1.0, 3000)
    got = ix.solve_ray_roots(p, h)
    agree = 0
    for row, hh, g in zip(p, h, got):
        ref = np.roots(row[::-1])
        ref = np.sort(ref[np.abs(ref.imag) < 1e-12].real)
        if np.any(np.abs(np.abs(ref) - hh) < 1e-7) or (len(ref) > 1 and np.min(np.diff(ref)) < 1e-5):
            continue  # too close to an interval end or a double root to compare
        ref = ref[np.abs(ref) <= hh]
        have = g[~np.isnan(g)]
        assert len(have) == len(ref)
        np.testing.assert_allclose(have, ref, atol=1e-10)
        # and each is a root to float precision
        value = ix.poly_value(row, have)
        scale = np.abs(row).sum()
        assert np.all(np.abs(value) <= 1e-14 * scale)
        agree += 1
    assert agree > 2500


def test_cubic_tangent_double_root_counts_once_and_simple_root_is_kept():
    # (s - 0.5)^2 (s + 0.25): a double root at a critical point of p
    p = poly_from_roots(2.0, [0.5, 0.5, -0.25])
    got = ix.solve_ray_roots(p[None], np.ones(1))[0]
    have = got[~np.isnan(got)]
    assert len(have) == 2
    assert have[0] == pytest.approx(-0.25, abs=1e-15)
    assert have[1] == pytest.approx(0.5, abs=1e-7)  # double root: sqrt(eps) conditioning


def test_roots_exactly_on_the_interval_ends_count_once():
    # roots at -0.5, 0.5 and 3 with h = 0.5: both ends are roots
    p = poly_from_roots(1.0, [-0.5, 0.5, 3.0])
    got = ix.solve_ray_roots(p[None], np.array([0.5]))[0]
    assert list(got[:2]) == [-0.5, 0.5] and np.isnan(got[2])
    q = np.array([[-0.25, 0.0, 1.0, 0.0]])  # quadratic s^2 - 1/4
    got = ix.solve_ray_roots(q, np.array([0.5]))[0]
    assert list(got[:2]) == [-0.5, 0.5]


def test_newton_iteration_stops_at_a_fixed_point():
    p = poly_from_roots(1.0, [0.1, 0.7, -2.0])
    lo, hi = np.array([0.0]), np.array([0.4])
    x = ix.bracketed_newton(p[None], lo, hi, np.array([ix.poly_value(p, 0.0) < 0]))
    again = ix.bracketed_newton(p[None], lo, hi, np.array([ix.poly_value(p, 0.0) < 0]), iterations=200)
    assert x[0] == again[0]
    assert x[0] == pytest.approx(0.1, abs=1e-16)


def test_cubic_with_tiny_leading_coefficient_behaves_like_its_quadratic():
    p = np.array([[-0.09, 0.0, 1.0, 1e-13]])  # ~ s^2 - 0.09
    got = ix.solve_ray_roots(p, np.ones(1))[0]
    np.testing.assert_allclose(got[:2], [-0.3, 0.3], atol=1e-12)


# ----------------------------------------------------- frames and culling
def random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_local_rays_recentre_on_the_closest_point():
    rng = np.random.default_rng(2)
    n = 100
    c, r = rng.normal(size=(n, 3)), rng.uniform(0.1, 2, n)
    o, d = rng.normal(size=(n, 3)) * 3, random_unit(rng, n)
    lr = ix.local_rays(c, r, o, d)
    np.testing.assert_allclose(np.einsum("ij,ij->i", lr.m, d), 0, atol=1e-12)
    # m is the local image of o + r s0 d
    np.testing.assert_allclose(c + r[:, None] * lr.m, o + (r * lr.s0)[:, None] * d, atol=1e-12)
    inside = lr.q < 1
    np.testing.assert_allclose(lr.h[inside] ** 2 + lr.q[inside], 1, atol=1e-12)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_ray_coefficients_equal_the_polynomial_module(degree):
    rng = np.random.default_rng(degree)
    n = 500
    width = {1: 4, 2: 10, 3: 20}[degree]
    k = np.zeros((n, 20))
    k[:, :width] = rng.normal(size=(n, width))
    m, d = rng.normal(size=(n, 3)) * 0.5, random_unit(rng, n)
    deg = np.full(n, degree, np.int8)
    np.testing.assert_allclose(ix.ray_coefficients(k, deg, m, d), ray_polynomial(k, m, d), atol=1e-13)
    np.testing.assert_allclose(ix.node_gradient(k[:, :10] if degree < 3 else k, m), gradient(k, m), atol=1e-13)


def test_mixed_degree_rows_and_roots_lie_on_the_primitive():
    rng = np.random.default_rng(9)
    n = 3000
    deg = rng.integers(1, 4, n).astype(np.int8)
    k = rng.normal(size=(n, 20))
    for dg, w in ((1, 4), (2, 10)):
        k[deg == dg, w:] = 0
    c, r = np.zeros((n, 3)), np.ones(n)
    o, d = rng.normal(size=(n, 3)) * 0.4, random_unit(rng, n)
    lr = ix.local_rays(c, r, o, d)
    roots = ix.intersect_local(k, deg, lr.m, d, lr.h)
    s = roots.s
    found = ~np.isnan(s)
    assert found.sum() > n // 3
    u = lr.m[:, None, :] + np.where(found, s, 0)[..., None] * d[:, None, :]
    g = evaluate(np.repeat(k[:, None, :], 3, axis=1), u)
    scale = np.abs(k).sum(axis=1)[:, None]
    assert np.all(np.abs(g[found]) <= 1e-12 * np.broadcast_to(scale, g.shape)[found])
    assert np.all(np.abs(s[found]) <= np.broadcast_to(lr.h[:, None], s.shape)[found])
    assert roots.accepted[found].all() and not roots.accepted[~found].any()


def test_backface_culling_keeps_entering_roots_and_depth_range_limits():
    # g = s^2 - 0.25 on the ray: enters (p' < 0) at -0.5, leaves at +0.5
    k = np.zeros((1, 20))
    k[0, 0], k[0, 4], k[0, 5], k[0, 6] = -0.25, 1, 1, 1
    m, d, h = np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.ones(1)
    deg = np.array([2], np.int8)
    both = ix.intersect_local(k, deg, m, d, h)
    assert list(both.s[0, :2]) == [-0.5, 0.5] and both.accepted[0, :2].all()
    front = ix.intersect_local(k, deg, m, d, h, cull_backfaces=True)
    assert list(front.accepted[0, :2]) == [True, False]
    clipped = ix.intersect_local(k, deg, m, d, h, s_min=np.array([-0.4]))
    assert list(clipped.accepted[0, :2]) == [False, True]
    inverted = ix.intersect_local(-k, deg, m, d, h, cull_backfaces=True)  # inside-out sphere
    assert list(inverted.accepted[0, :2]) == [False, True]
