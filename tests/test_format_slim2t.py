"""The authors' .slim2t format: the layout from the spec, conversions both
ways within float32, level order, malformed files; what the authors'
viewer's reader (transcribed below) loads; cubic fits reduced to quadrics
(core/model/degree_reduction.py) and the error that reports."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from slim_verify import fuzz_cases
from slim_addon.core.formats import slim2t as format_slim2t
from slim_verify import shapes
from slim_addon.core.errors import SlimFormatError, SlimInputError
from slim_addon.core.formats.model_io import load_model, model_from_bytes, model_to_bytes, save_model
from slim_addon.core.model import SlimModel
from slim_addon.core.model import degree_reduction
from slim_addon.core.model.degree_reduction import reduce_cubics
from slim_addon.core.model.polynomial import distance_estimate, evaluate, monomial_basis
from slim_addon.core.model.projection import project_local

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


def test_degree_one_nodes_are_written_as_quadrics_and_read_back_linear():
    model = shapes.plane_patches(cells=2)
    data = model_to_bytes(model, ".slim2t")
    assert format_slim2t.HEADER.unpack_from(data, 0) == (2, model.node_count, 1)
    rows = np.frombuffer(data, dtype="<f4", offset=12).reshape(model.node_count, 16)
    np.testing.assert_array_equal(rows[:, 3:9], 0)  # zero quadratic terms
    back = model_from_bytes(data, ".slim2t")
    np.testing.assert_array_equal(back.degrees, 1)
    local_values_close(model, back, np.random.default_rng(4))
    mixed = fuzz_cases.quadric_model(12)
    back = model_from_bytes(model_to_bytes(mixed, ".slim2t"), ".slim2t")
    np.testing.assert_array_equal(back.degrees, mixed.degrees)
    # Files with header +-1 (older writers) still read.
    old = model_from_bytes(fuzz_cases.slim2t_bytes(-1, rows), ".slim2t")
    assert old.oriented is False
    np.testing.assert_array_equal(old.degrees, 1)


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
    with pytest.raises(SlimInputError, match="node 2 is cubic") as info:
        model_to_bytes(fuzz_cases.small_model(), ".slim2t")
    assert "--reduce-cubics" in str(info.value) and "--max-degree 2" in str(info.value)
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


# ------------------------------------------------ the authors' viewer's reader
# A transcription of the read path of kanait/slimviewGPU (the authors' public
# viewer), commit 9ae86e56157177869bb4e054416ec298efe178ea:
# SlimTreeIO.hxx, SlimTreeIO<T>::inputFromFile, with BasisFunction.hxx's
# LINEAR / QUADRATIC / CUBIC (1 / 2 / 3), QUADRATIC_COEFF (10),
# Quadratic<T>::setCoeffs (coeff(i - 3) = c[i], i = 3..12) and poly_.
# The same fields in the same order and the same degree branch: the CUBIC
# and the linear (else) branches are `#if 0` upstream, so they read nothing
# and the balls stay empty.
VIEWER_LINEAR, VIEWER_QUADRATIC, VIEWER_CUBIC = 1, 2, 3
VIEWER_QUADRATIC_COEFF = 10


def viewer_read(data: bytes) -> dict:
    N = struct.unpack_from("<3i", data, 0)  # std::fread(N, sizeof(int), 3, in)
    pos = 12
    degree = N[0]
    num_slimballs = N[1]
    if degree < 0:
        degree = -degree
        oriented = False
    else:
        oriented = True
    num_user_defined = N[2]
    balls = []
    for i in range(num_slimballs):
        ball = {"id": i, "coeffs": None, "parent": None, "children": []}  # addSlimBall(); setID(id)
        balls.append(ball)
        if degree == VIEWER_CUBIC:
            pass  # #if 0
        elif degree == VIEWER_QUADRATIC:
            num_param = 3 + 1 + VIEWER_QUADRATIC_COEFF + 1 + num_user_defined
            assert pos + 4 * num_param <= len(data), "short fread: the viewer would read garbage"
            cc = np.frombuffer(data, dtype="<f4", count=num_param, offset=pos)  # float, then T
            pos += 4 * num_param
            c = cc.astype(np.float64)
            ball["center"] = c[0:3]
            ball["coeffs"] = c[3:3 + VIEWER_QUADRATIC_COEFF]  # i = 3 .. QUADRATIC_COEFF_ALL - 2
            ball["support"] = c[13]
            parent_id = int(c[14])  # (int) c[14]
            if parent_id != -1:
                # slimtree().slimball(parent_id - 1): must be a ball already read.
                assert 1 <= parent_id <= i, f"ball {i}: parent id {parent_id} is not an earlier ball"
                ball["parent"] = parent_id - 1
                balls[parent_id - 1]["children"].append(i)
            # userDefined() reads userDefined_[0] for the LOD range: needs one.
            assert num_user_defined >= 1
            ball["user"] = c[15:15 + num_user_defined]
        else:
            pass  # #if 0 (LINEAR)
    return {"degree": degree, "oriented": oriented, "user_values": num_user_defined, "balls": balls,
            "read": pos}


def viewer_poly(c: np.ndarray, x, y, z):
    """Quadratic<T>::poly_ at unscaled local coordinates p - centre."""
    return ((c[0] * x + c[3] * y + c[6]) * x
            + (c[1] * y + c[4] * z + c[7]) * y
            + (c[2] * z + c[5] * x + c[8]) * z + c[9])


def assert_viewer_loads(model: SlimModel, data: bytes, rng) -> dict:
    """The viewer's reader takes every ball of `data` through its quadric
    branch, reads the whole file, and sees model's nodes (in level order)
    with their parents, supports, errors and world fields."""
    parsed = viewer_read(data)
    balls = parsed["balls"]
    assert parsed["degree"] == VIEWER_QUADRATIC and len(balls) == model.node_count
    assert all(b["coeffs"] is not None for b in balls), "the viewer skipped balls"
    assert parsed["read"] == len(data) and parsed["oriented"] is model.oriented
    order = format_slim2t.level_order(model)
    rank = np.empty(model.node_count, dtype=np.int64)
    rank[order] = np.arange(model.node_count)
    for i, ball in enumerate(balls):
        node = int(order[i])
        parent = int(model.parents[node])
        assert ball["parent"] == (None if parent < 0 else int(rank[parent]))
        np.testing.assert_allclose(ball["center"], model.centers[node], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(ball["support"], model.radii[node], rtol=1e-6)
        np.testing.assert_allclose(ball["user"][0], model.errors[node], rtol=1e-6, atol=1e-30)
    # The viewer's field at world points of each support is ours (float32).
    centers = np.array([b["center"] for b in balls])
    coeffs = np.array([b["coeffs"] for b in balls])
    ours = model.subset(order)
    u = shapes._unit_ball(rng, 32 * len(balls)).reshape(len(balls), 32, 3)
    x = ours.centers[:, None] + ours.radii[:, None, None] * u
    d = x - centers[:, None]
    seen = viewer_poly(coeffs.T[:, :, None], d[..., 0], d[..., 1], d[..., 2])
    expect = evaluate(ours.coeffs[:, None], (x - ours.centers[:, None]) / ours.radii[:, None, None])
    scale = np.abs(ours.coeffs).sum(axis=1)[:, None]
    assert np.max(np.abs(seen - expect) / scale) < 1e-5
    return parsed


def test_the_viewer_reads_a_linear_only_model():
    model = shapes.plane_patches(cells=4)
    assert np.all(model.degrees == 1)
    data = model_to_bytes(model, ".slim2t")
    parsed = assert_viewer_loads(model, data, np.random.default_rng(10))
    assert all(np.all(b["coeffs"][:6] == 0) for b in parsed["balls"])
    back = model_from_bytes(data, ".slim2t")
    np.testing.assert_array_equal(back.degrees, 1)
    local_values_close(model.subset(format_slim2t.level_order(model)), back, np.random.default_rng(11))


@pytest.mark.parametrize("oriented", [True, False])
def test_the_viewer_reads_a_mixed_linear_and_quadric_model(oriented):
    model = fuzz_cases.quadric_model(12)
    model.oriented = oriented
    assert set(model.degrees.tolist()) == {1, 2}
    data = model_to_bytes(model, ".slim2t")
    assert format_slim2t.HEADER.unpack_from(data, 0)[0] == (2 if oriented else -2)
    assert_viewer_loads(model, data, np.random.default_rng(12))
    back = model_from_bytes(data, ".slim2t")
    expect = model.subset(format_slim2t.level_order(model))
    np.testing.assert_array_equal(back.degrees, expect.degrees)
    local_values_close(expect, back, np.random.default_rng(13))


# ----------------------------------------------- cubic fits, reduced to quadrics
@pytest.fixture(scope="module")
def cubic_fit():
    """A default (max degree 3) fit of 3,000 torus points with cubic leaves."""
    from slim_addon import api

    rng = np.random.default_rng(0)
    a, b = rng.uniform(0.0, 2 * np.pi, (2, 3000))
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    normals = np.cos(b)[:, None] * ring + np.sin(b)[:, None] * np.array([0.0, 0.0, 1.0])
    model = api.fit(ring + 0.35 * normals, normals=normals, tolerance=0.004)
    assert np.any(model.degrees[model.is_leaf] == 3)
    return model


@pytest.fixture(scope="module")
def reduced_fit(cubic_fit):
    return reduce_cubics(cubic_fit)


def test_a_reduced_cubic_fit_is_what_the_viewer_reads(cubic_fit, reduced_fit, tmp_path):
    with pytest.raises(SlimInputError, match="is cubic.*--reduce-cubics.*--max-degree 2"):
        save_model(cubic_fit, tmp_path / "fit.slim2t")
    assert not list(tmp_path.iterdir())
    reduced, report = reduced_fit
    cubic = cubic_fit.degrees == 3
    assert report.nodes == int(cubic.sum()) and report.leaves == int((cubic & cubic_fit.is_leaf).sum())
    np.testing.assert_array_equal(reduced.degrees, np.where(cubic, 2, cubic_fit.degrees))
    np.testing.assert_array_equal(reduced.coeffs[~cubic], cubic_fit.coeffs[~cubic])
    for name in ("centers", "radii", "parents", "errors"):
        np.testing.assert_array_equal(getattr(reduced, name), getattr(cubic_fit, name))
    assert save_model(reduced, tmp_path / "fit.slim2t") == []
    data = (tmp_path / "fit.slim2t").read_bytes()
    assert_viewer_loads(reduced, data, np.random.default_rng(14))
    back = load_model(tmp_path / "fit.slim2t")
    assert back.degrees.max() == 2
    local_values_close(reduced.subset(format_slim2t.level_order(reduced)), back, np.random.default_rng(15))


def test_the_reported_error_is_the_distance_between_the_zero_sets(cubic_fit, reduced_fit):
    reduced, report = reduced_fit
    tol = cubic_fit.metadata["fit"]["tolerance"]
    assert report.tolerance == tol and report.max_tolerances == pytest.approx(report.max_distance / tol)
    assert report.unmatched == 0 and report.samples > 0
    assert cubic_fit.degrees[report.worst_node] == 3 and cubic_fit.is_leaf[report.worst_node]
    assert not cubic_fit.is_leaf[report.inner_worst_node]
    assert f"{report.max_distance:.3g} model units ({report.max_tolerances:.3g} tolerances)" in report.summary()
    # Independently: random points of each cubic leaf's zero set inside its
    # support, and their first-order distance to the quadric's, model units.
    leaves = np.flatnonzero((cubic_fit.degrees == 3) & cubic_fit.is_leaf)
    rng = np.random.default_rng(16)
    owner = np.repeat(np.arange(len(leaves)), 400)
    start = shapes._unit_ball(rng, len(owner))
    on, ok = project_local(cubic_fit.coeffs[leaves], start, owner=owner, tolerance=1e-10, steps=40,
                           support_radius=1.0, max_step=0.25)
    dist = distance_estimate(reduced.coeffs[leaves][owner[ok]], on[ok], cubic_fit.radii[leaves][owner[ok]])
    per_leaf = np.zeros(len(leaves))
    np.maximum.at(per_leaf, owner[ok], dist)
    assert 0.5 * report.max_distance < per_leaf.max() < 1.5 * report.max_distance, (per_leaf.max(), report)
    # Units: the same model twice as large reports twice the distance.
    big, big_report = reduce_cubics(cubic_fit.transformed(2.0, np.zeros(3)), tolerance=2 * tol)
    assert big_report.max_distance == pytest.approx(2 * report.max_distance, rel=1e-6)
    assert big_report.max_tolerances == pytest.approx(report.max_tolerances, rel=1e-6)


def test_weighting_toward_the_zero_set_beats_plain_least_squares(cubic_fit, reduced_fit):
    reduced, _ = reduced_fit
    leaves = np.flatnonzero((cubic_fit.degrees == 3) & cubic_fit.is_leaf)
    k = cubic_fit.coeffs[leaves]
    u = degree_reduction.unit_ball_lattice()
    basis = monomial_basis(u)
    plain = np.zeros_like(k)
    plain[:, :10] = np.linalg.lstsq(basis[:, :10], (k @ basis.T).T, rcond=None)[0].T
    ours, _, _ = degree_reduction.zero_set_distance(k, reduced.coeffs[leaves])
    theirs, _, _ = degree_reduction.zero_set_distance(k, plain)
    assert ours.max() < theirs.max() and np.median(ours) < np.median(theirs), (ours.max(), theirs.max())


def test_reduction_is_exact_for_quadrics_and_per_node_in_batches(monkeypatch):
    model = fuzz_cases.quadric_model(9)
    as_cubic = model.copy()
    as_cubic.degrees[:] = 3  # cubic nodes whose cubic terms are zero
    out, report = reduce_cubics(as_cubic)
    assert report.nodes == 9 and report.tolerance is None and report.max_tolerances is None
    np.testing.assert_allclose(out.coeffs, model.coeffs, rtol=0, atol=1e-9 * np.abs(model.coeffs).max())
    assert report.max_distance < 1e-8 and report.inner_max_distance < 1e-8
    k = fuzz_cases.small_model(40).coeffs
    k[:, 10:] = np.random.default_rng(17).normal(size=(40, 10)) * 0.2
    whole = degree_reduction.best_quadrics(k)
    monkeypatch.setattr(degree_reduction, "CHUNK", 7)
    np.testing.assert_allclose(degree_reduction.best_quadrics(k), whole, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(degree_reduction.best_quadrics(k[5:6]), whole[5:6], rtol=1e-10, atol=1e-12)
    same, none = reduce_cubics(model)
    assert none.nodes == 0 and none.summary() == "no cubic nodes: nothing reduced"
    np.testing.assert_array_equal(same.coeffs, model.coeffs)


def test_convert_refuses_cubics_or_reduces_them_on_request(cubic_fit, tmp_path, capsys):
    from slim_addon.cli.main import main

    save_model(cubic_fit, tmp_path / "fit.slim")
    assert main(["convert", str(tmp_path / "fit.slim"), str(tmp_path / "fit.slim2t")]) == 1
    err = capsys.readouterr().err
    assert "is cubic" in err and "--reduce-cubics" in err and "--max-degree 2" in err
    assert not (tmp_path / "fit.slim2t").exists()
    assert main(["convert", str(tmp_path / "fit.slim"), str(tmp_path / "fit.slim2t"), "--reduce-cubics"]) == 0
    out = capsys.readouterr().out
    assert "largest added error on the" in out and "tolerances" in out and "wrote" in out
    data = (tmp_path / "fit.slim2t").read_bytes()
    assert_viewer_loads(reduce_cubics(cubic_fit)[0], data, np.random.default_rng(18))


def test_reduction_reports_progress_and_a_raise_cancels_it(monkeypatch):
    from slim_addon.core.errors import SlimCancelled

    model = fuzz_cases.small_model(30)
    before = model.coeffs.copy()
    monkeypatch.setattr(degree_reduction, "CHUNK", 4)  # several chunks per stage
    seen = []
    reduce_cubics(model, progress=lambda fraction, message: seen.append((fraction, message)))
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == pytest.approx(1.0) and len(seen) > 6
    assert np.all(np.diff(fractions) >= 0) and all(m.startswith("Reduce cubics: ") for _, m in seen)

    def cancel(fraction, _message):
        if fraction > 0.5:
            raise SlimCancelled("cancelled")

    with pytest.raises(SlimCancelled):
        reduce_cubics(model, progress=cancel)
    np.testing.assert_array_equal(model.coeffs, before)
