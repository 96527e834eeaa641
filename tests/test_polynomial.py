"""The one polynomial kernel (polynomial.evaluate_jet) and the one zero-set
projector (projection.newton_project / project_local)."""

import numpy as np
import pytest

from slim_addon.core.model.polynomial import (
    N_COEFFS, coefficient_columns, evaluate, evaluate_jet, gradient, monomial_basis,
    monomial_gradient_basis, ray_polynomial)
from slim_addon.core.model.projection import newton_project, project_local


def random_rows(degree: int, n: int = 400, seed: int = 0):
    rng = np.random.default_rng(seed + degree)
    k = np.zeros((n, 20))
    k[:, :N_COEFFS[degree]] = rng.standard_normal((n, N_COEFFS[degree]))
    u = rng.uniform(-1.0, 1.0, (n, 3))
    return k, u


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_kernel_equals_the_monomial_basis(degree):
    k, u = random_rows(degree)
    jet = evaluate_jet(k, u, order=2)
    np.testing.assert_allclose(jet.value, np.einsum("pk,pk->p", monomial_basis(u), k), rtol=0, atol=1e-13)
    np.testing.assert_allclose(jet.gradient, np.einsum("pdk,pk->pd", monomial_gradient_basis(u), k),
                               rtol=0, atol=1e-13)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_kernel_derivatives_match_finite_differences(degree):
    k, u = random_rows(degree)
    jet = evaluate_jet(k, u, order=2)
    eps = 1e-6
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = eps
        fd_value = (evaluate(k, u + step) - evaluate(k, u - step)) / (2 * eps)
        fd_grad = (gradient(k, u + step) - gradient(k, u - step)) / (2 * eps)
        np.testing.assert_allclose(jet.gradient[:, axis], fd_value, rtol=0, atol=1e-7)
        np.testing.assert_allclose(jet.hessian[:, axis, :], fd_grad, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(jet.hessian, np.swapaxes(jet.hessian, 1, 2))


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_trimmed_columns_give_the_full_result(degree):
    # coefficient_columns drops the all-zero blocks: the short path must give
    # what the full 20-column path gives, and be chosen.
    k, u = random_rows(degree)
    cols = coefficient_columns(k)
    assert len(cols) == N_COEFFS[degree]
    full, short = evaluate_jet(k, u, order=2), evaluate_jet(list(cols), u, order=2)
    np.testing.assert_allclose(short.value, full.value, rtol=0, atol=1e-14)
    np.testing.assert_allclose(short.gradient, full.gradient, rtol=0, atol=1e-14)
    np.testing.assert_allclose(short.hessian, full.hessian, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ray_polynomial(list(cols), u, u[::-1]), ray_polynomial(k, u, u[::-1]),
                               rtol=0, atol=1e-14)


def test_columns_broadcast_against_sample_grids():
    # (N, 1) columns against u (N, S, 3): every node with its own samples.
    k, _ = random_rows(3, n=30)
    u = np.random.default_rng(7).uniform(-1, 1, (30, 8, 3))
    jet = evaluate_jet([c[:, None] for c in coefficient_columns(k)], u, order=1)
    paired = np.broadcast_to(k[:, None, :], (30, 8, 20))
    np.testing.assert_allclose(jet.value, np.einsum("nsk,nsk->ns", monomial_basis(u), paired), atol=1e-13)
    assert jet.gradient.shape == (30, 8, 3)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_ray_polynomial_is_g_on_the_line(degree):
    k, m = random_rows(degree)
    d = np.random.default_rng(5).standard_normal((len(k), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = ray_polynomial(k, m, d)
    for s in (-0.9, -0.3, 0.4, 1.1):
        np.testing.assert_allclose(((p[:, 3] * s + p[:, 2]) * s + p[:, 1]) * s + p[:, 0],
                                   evaluate(k, m + s * d), rtol=0, atol=1e-12)


def test_kernel_rejects_a_wrong_column_count():
    with pytest.raises(ValueError):
        evaluate_jet(np.zeros((3, 7)), np.zeros((3, 3)))


# ---------------------------------------------------------------- the projector
def sphere_plane_cubic():
    """Three node polynomials, each with a known zero set: the sphere
    |u| = 0.6, the plane z = 0.2, and the cubic z = 0.3 x^3 (a graph)."""
    k = np.zeros((3, 20))
    k[0, 0], k[0, 4:7] = -0.36, 1.0
    k[1, 0], k[1, 3] = -0.2, 1.0
    k[2, 3], k[2, 10] = 1.0, -0.3
    return k


def test_projector_lands_on_each_zero_set_within_its_tolerance():
    k = sphere_plane_cubic()
    rng = np.random.default_rng(3)
    owner = np.repeat(np.arange(3), 200)
    u0 = rng.uniform(-0.7, 0.7, (len(owner), 3))
    u0[owner == 0] += 0.05 * np.sign(u0[owner == 0])  # keep clear of the sphere's centre
    for tol in (1e-6, 1e-12):
        u, ok = project_local(k, u0, owner=owner, tolerance=tol, steps=30)
        assert ok.all()
        jet = evaluate_jet(k[owner], u, order=1)
        assert np.all(np.abs(jet.value) <= tol * np.sqrt(jet.gradient_norm2))
    # The feet are on the known surfaces.
    np.testing.assert_allclose(np.linalg.norm(u[owner == 0], axis=1), 0.6, atol=1e-11)
    np.testing.assert_allclose(u[owner == 1, 2], 0.2, atol=1e-11)
    x = u[owner == 2]
    np.testing.assert_allclose(x[:, 2], 0.3 * x[:, 0] ** 3, atol=1e-11)


def test_projector_stops_rows_at_the_tolerance_and_polish_refines_them():
    k = sphere_plane_cubic()[:1]
    u0 = np.array([[0.9, 0.0, 0.0]])
    u, ok = project_local(k, u0, tolerance=1e-3, steps=30)
    u_polished, ok_p = project_local(k, u0, tolerance=1e-3, steps=30, polish=True)
    assert ok and ok_p
    d, d_polished = abs(np.linalg.norm(u) - 0.6), abs(np.linalg.norm(u_polished) - 0.6)
    assert 1e-7 < d <= 1e-3 and d_polished < 1e-10  # 3e-6 -> ~8e-12: Newton squares it


def test_projector_respects_the_step_cap():
    k = sphere_plane_cubic()[1:2]  # the plane z = 0.2: one full Newton step from any start
    u0 = np.array([[0.0, 0.0, -0.8]])
    path = [u0[0]]
    for steps in range(1, 6):
        u, ok = project_local(k, u0, tolerance=1e-12, steps=steps, max_step=0.25)
        path.append(u[0])
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.all(lengths <= 0.25 + 1e-15)
    np.testing.assert_allclose(path[-1], [0.0, 0.0, 0.2], atol=1e-15)  # 4 capped steps, then exact


def test_projector_converges_only_inside_the_support():
    # The plane z = 0.2 seen from far out: the foot (x, y, 0.2) is outside the
    # unit ball when |(x, y)| > ~0.98, and must not count as converged there.
    k = sphere_plane_cubic()[1:2]
    u0 = np.array([[0.5, 0.0, -0.3], [0.99, 0.0, -0.1], [0.0, 0.0, 0.6]])
    u, ok = project_local(k, u0, owner=np.zeros(3, np.int64), tolerance=1e-12, steps=5, support_radius=1.0)
    np.testing.assert_array_equal(ok, [True, False, True])
    np.testing.assert_allclose(u[:, 2], 0.2, atol=1e-15)  # it got there, it is just outside


def test_projector_gives_up_on_invalid_rows_and_vanishing_gradients():
    k = sphere_plane_cubic()[:1]
    # The sphere's centre: grad g = 0, no step possible.
    u, ok = project_local(k, np.zeros((1, 3)), tolerance=1e-9, steps=10)
    assert not ok[0] and np.all(u == 0)
    # A jet that calls every row invalid converges nothing and moves nothing.
    x0 = np.array([[0.3, 0.1, 0.2]])

    def invalid(points, rows):
        return np.ones(len(points)), np.ones((len(points), 3)), np.zeros(len(points), bool)

    x, ok = newton_project(invalid, x0, tolerance=1e-9, steps=5)
    assert not ok[0] and np.array_equal(x, x0)
    # min_gradient: a gradient of norm 1e-3 is refused above that floor.
    weak = sphere_plane_cubic()[1:2] * 1e-3
    _, ok = project_local(weak, np.array([[0.0, 0.0, 0.5]]), tolerance=1e-9, steps=5, min_gradient=1e-2)
    assert not ok[0]
