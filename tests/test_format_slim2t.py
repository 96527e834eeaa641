"""The authors' .slim2t format: the layout from the spec, conversions both
ways within float32, level order, and malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slim_verify import fuzz_cases
from slim_addon.core.formats import slim2t as format_slim2t
from slim_verify import shapes
from slim_addon.core.errors import SlimFormatError, SlimInputError
from slim_addon.core.formats.model_io import load_model, model_from_bytes, model_to_bytes, save_model
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import evaluate, monomial_basis

REPO = Path(__file__).resolve().parents[1]


def local_values_close(a: SlimModel, b: SlimModel, rng, per_node: int = 64, rtol: float = 1e-6) -> float:
    """Worst |g_a - g_b| at the same local points of every support, relative
    to the size of the terms summed (sum |c_k m_k(u)|); asserts <= rtol."""
    u = shapes._unit_ball(rng, a.node_count * per_node).reshape(a.node_count, per_node, 3)
    basis = monomial_basis(u)
    ga = np.einsum("nsk,nk->ns", basis, a.coeffs)
    gb = np.einsum("nsk,nk->ns", basis, b.coeffs)
    scale = np.einsum("nsk,nk->ns", np.abs(basis), np.abs(a.coeffs))
    worst = float(np.max(np.abs(ga - gb) / scale))
    assert worst <= rtol, worst
    return worst


def test_hand_written_file_follows_the_spec():
    """Three balls written by hand from the spec: a root holding a sphere of
    radius R about S, a child ball on that sphere, and a planar child."""
    S, R = np.array([0.3, -0.2, 0.5]), 0.8
    rows = []
    # Root: centre S, f(d) = |d|^2 - R^2, radius 1.2 R, error 0.05, extra user value 9.
    rows.append([*S, 1, 1, 1, 0, 0, 0, 0, 0, 0, -R * R, 1.2 * R, -1, 0.05, 9.0])
    c = S + R * np.array([0.0, 0.6, 0.8])
    lin = 2 * (c - S)  # f(d) = |d|^2 + 2 (c - S).d on the sphere (constant 0)
    rows.append([*c, 1, 1, 1, 0, 0, 0, *lin, 0.0, 0.25, 1, 0.001, 9.0])
    # A plane z = S_z + R through its centre: f(d) = d_z, degree 1 (parent is ball 1).
    top = S + np.array([0, 0, R])
    rows.append([*top, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0.1, 1, 0.0, 9.0])
    data = fuzz_cases.slim2t_bytes(-2, np.array(rows))
    model = format_slim2t.decode(data)

    assert model.oriented is False
    np.testing.assert_array_equal(model.parents, [-1, 0, 0])
    np.testing.assert_array_equal(model.degrees, [2, 2, 1])
    np.testing.assert_allclose(model.errors, [0.05, 0.001, 0.0], rtol=1e-6)
    r = np.float32(0.25)
    expect = np.zeros(20)
    expect[1:4] = lin.astype(np.float32) * r
    expect[4:7] = r * r
    np.testing.assert_allclose(model.coeffs[1], expect, rtol=1e-7)
    # On the sphere every node of it is zero, inside negative.
    rng = np.random.default_rng(0)
    for node in (0, 1):
        d = rng.normal(size=(4000, 3))
        on = S + R * d / np.linalg.norm(d, axis=1, keepdims=True)
        on = on[np.linalg.norm(on - model.centers[node], axis=1) < model.radii[node]]
        g = evaluate(model.coeffs[node], (on - model.centers[node]) / model.radii[node])
        assert len(on) > 5 and np.max(np.abs(g)) < 1e-6
        inside = evaluate(model.coeffs[node], (S + 0.9 * (model.centers[node] - S) - model.centers[node])
                          / model.radii[node])
        assert inside < 0
    assert model.metadata["source"] == {"format": "slim2t", "user_values": 2}


def test_sample_file_matches_its_slim_twin_and_rewrites_to_the_same_bytes():
    path = REPO / "sample_models" / "torus.slim2t"
    twin = load_model(REPO / "sample_models" / "torus.slim")
    model = load_model(path)
    np.testing.assert_array_equal(model.parents, twin.parents)
    np.testing.assert_allclose(model.centers, twin.centers, rtol=0, atol=1e-7)
    worst = local_values_close(twin, model, np.random.default_rng(1))
    assert worst > 0  # float32 storage really happened
    assert model_to_bytes(model, ".slim2t") == path.read_bytes()


@pytest.mark.parametrize("oriented", [True, False])
def test_export_import_keeps_every_local_function_value(oriented):
    model = shapes.ellipsoid(center=(0.4, -0.3, 0.2), axes=(1.5, 0.9, 0.6), n_nodes=60, levels=2)
    model.oriented = oriented
    back = model_from_bytes(model_to_bytes(model, ".slim2t"), ".slim2t")
    assert back.oriented is oriented
    local_values_close(model, back, np.random.default_rng(2))
    # The same world points see the same functions (float32 centres and radii).
    rng = np.random.default_rng(3)
    x = model.centers[:, None] + model.radii[:, None, None] * shapes._unit_ball(rng, 32)[None]
    ga = evaluate(model.coeffs[:, None], (x - model.centers[:, None]) / model.radii[:, None, None])
    gb = evaluate(back.coeffs[:, None], (x - back.centers[:, None]) / back.radii[:, None, None])
    scale = np.abs(model.coeffs).sum(axis=1)[:, None]
    assert np.max(np.abs(ga - gb) / scale) < 1e-6
    np.testing.assert_allclose(back.errors, model.errors, rtol=1e-6, atol=1e-30)


def test_degree_one_nodes_stay_linear_and_the_header_says_so():
    model = shapes.plane_patches(cells=2)
    data = model_to_bytes(model, ".slim2t")
    assert format_slim2t.HEADER.unpack_from(data, 0) == (1, model.node_count, 1)
    back = model_from_bytes(data, ".slim2t")
    np.testing.assert_array_equal(back.degrees, 1)
    local_values_close(model, back, np.random.default_rng(4))
    mixed = fuzz_cases.quadric_model(12)
    back = model_from_bytes(model_to_bytes(mixed, ".slim2t"), ".slim2t")
    np.testing.assert_array_equal(back.degrees, mixed.degrees)


def test_export_writes_level_by_level_and_remaps_parents():
    base = fuzz_cases.quadric_model(6)
    # Children before their parents: 0 <- 3 <- {1, 4}, 0 <- 2, 5 a second root.
    parents = np.array([-1, 3, 0, 0, 3, -1])
    order = np.array([4, 1, 3, 0, 5, 2])  # shuffle so the file order must change
    inv = np.argsort(order)
    shuffled = SlimModel(base.centers[order], base.radii[order], base.degrees[order], base.coeffs[order],
                         np.where(parents[order] < 0, -1, inv[np.clip(parents[order], 0, None)]),
                         base.errors[order])
    shuffled.validate()
    data = model_to_bytes(shuffled, ".slim2t")
    rows = np.frombuffer(data, dtype="<f4", offset=12).reshape(6, 16)
    back = model_from_bytes(data, ".slim2t")
    levels = back.levels
    assert np.all(np.diff(levels) >= 0), levels  # level by level
    assert rows[0, 14] == -1 and set(rows[:, 14]) <= {-1.0, *range(1, 7)}
    expect = shuffled.subset(format_slim2t.level_order(shuffled))
    np.testing.assert_array_equal(back.parents, expect.parents)
    local_values_close(expect, back, np.random.default_rng(5))


def test_user_values_other_than_one():
    model = fuzz_cases.quadric_model(4)
    good = model_to_bytes(model, ".slim2t")
    rows = np.frombuffer(good, dtype="<f4", offset=12).reshape(4, 16)
    none = model_from_bytes(fuzz_cases.slim2t_bytes(2, rows[:, :15]), ".slim2t")
    np.testing.assert_array_equal(none.errors, 0)
    three = np.concatenate([rows, np.full((4, 2), 7.0, "<f4")], axis=1)
    back = model_from_bytes(fuzz_cases.slim2t_bytes(2, three), ".slim2t")
    np.testing.assert_array_equal(back.errors, rows[:, 15].astype(np.float64))
    assert back.metadata["source"]["user_values"] == 3


def test_cubic_and_float32_overflowing_models_are_refused(tmp_path):
    with pytest.raises(SlimInputError, match="node 2 is cubic"):
        model_to_bytes(fuzz_cases.small_model(), ".slim2t")
    big = fuzz_cases.quadric_model(3)
    big.radii[1] = 1e-5
    big.coeffs[1, 4] = 1e30  # 1e30 / r^2 = 1e40: beyond float32
    with pytest.raises(SlimInputError, match="node 1: xx .* overflows"):
        save_model(big, tmp_path / "big.slim2t")
    tiny = fuzz_cases.quadric_model(3)
    tiny.radii[2] = 1e-50
    tiny.coeffs[2] = 0
    tiny.coeffs[2, 1] = 1e-50  # unscaled 1: only the radius is out of float32 range
    with pytest.raises(SlimInputError, match="node 2: radius .* underflows"):
        model_to_bytes(tiny, ".slim2t")
    assert not (tmp_path / "big.slim2t").exists()


@pytest.mark.parametrize("case", fuzz_cases.slim2t_cases(), ids=lambda c: c.name)
def test_malformed_file_gives_a_clear_format_error(case, tmp_path):
    path = tmp_path / "bad.slim2t"
    path.write_bytes(case.data)
    with pytest.raises(SlimFormatError) as info:
        load_model(path)
    assert case.expect in str(info.value).lower(), str(info.value)


def test_at_least_twelve_kinds_of_malformed_file():
    assert len({c.expect for c in fuzz_cases.slim2t_cases()}) >= 12


def test_random_mutations_only_ever_give_format_errors():
    rng = np.random.default_rng(6)
    good = model_to_bytes(fuzz_cases.quadric_model(), ".slim2t")
    for _ in range(600):
        data = good
        for _ in range(int(rng.integers(1, 4))):
            data = fuzz_cases.mutate(data, rng, ".slim2t")
        try:
            model = format_slim2t.decode(data)
        except SlimFormatError:
            continue
        model.validate()


@pytest.mark.parametrize("offset, warns", [(0.0, False), (1e3, False), (1e5, True), (1e7, True)])
def test_far_centres_warn_about_float32_rounding(tmp_path, offset, warns):
    base = shapes.sphere(radius=1.0, n_nodes=60)
    model = SlimModel(base.centers + [offset, 0.0, 0.0], base.radii, base.degrees, base.coeffs, base.parents,
                      base.errors, oriented=base.oriented)
    ratio, node = format_slim2t.centre_rounding(model)
    warnings = save_model(model, tmp_path / "m.slim2t")
    moved = np.linalg.norm(load_model(tmp_path / "m.slim2t").centers - model.centers, axis=1) / model.radii
    assert ratio == pytest.approx(moved.max(), rel=1e-9) and node == int(np.argmax(moved))
    assert bool(warnings) == warns
    if warns:
        assert f"{ratio:.2g} support radii" in warnings[0] and "keep .slim" in warnings[0]
    assert save_model(model, tmp_path / "m.slim") == []  # float64: nothing lost


def test_convert_prints_the_float32_warning_and_still_writes(tmp_path, capsys):
    from slim_addon.cli.main import main

    base = shapes.sphere(radius=1.0, n_nodes=60)
    far = SlimModel(base.centers + [0.0, 0.0, 1e6], base.radii, base.degrees, base.coeffs, base.parents,
                    base.errors, oriented=base.oriented)
    save_model(far, tmp_path / "far.slim")
    assert main(["convert", str(tmp_path / "far.slim"), str(tmp_path / "far.slim2t")]) == 0
    captured = capsys.readouterr()
    assert captured.err.startswith("warning: .slim2t stores centres as float32") and captured.err.count("\n") == 1
    assert (tmp_path / "far.slim2t").exists() and "wrote" in captured.out
