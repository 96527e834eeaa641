"""Crop (core/model/crop.py and the CLI's `crop`): the kept leaves are those
whose supports meet the region, with all their ancestors; keep and remove
split the leaves; a box-shaped mesh crops as the box; the cropped model
renders only inside the box; bad regions and empty results are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slim_addon import api
from slim_addon.cli import main as cli_main
from slim_addon.core.errors import SlimInputError
from slim_addon.core.formats.mesh_io import write_mesh
from slim_addon.core.formats.model_io import load_model, save_model
from slim_addon.core.model.crop import BoxRegion, MeshRegion, _squared_distance, crop, inside_mesh
from slim_addon.core.render.camera import Camera
from slim_verify.shapes import torus

REPO = Path(__file__).resolve().parents[1]
TORUS = REPO / "sample_models" / "torus.slim"
# An oblique box over one side of the unit torus (major 1, minor 0.4).
ROTATION = np.array([[np.cos(0.4), -np.sin(0.4), 0.0], [np.sin(0.4), np.cos(0.4), 0.0], [0.0, 0.0, 1.0]])
BOX = BoxRegion.from_center_size((0.9, 0.35, 0.1), (0.9, 1.1, 0.7), ROTATION)


@pytest.fixture(scope="module")
def model():
    return torus(n_nodes=800, levels=2)


def brute_meets(region: BoxRegion, centers, radii):
    """Sphere-box test by dense sampling of the box (independent of crop.py)."""
    g = np.linspace(-1.0, 1.0, 41)
    unit = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = unit @ region.matrix[:3, :3].T + region.matrix[:3, 3]
    d = np.sqrt(((centers[:, None, :] - pts[None]) ** 2).sum(-1)).min(axis=1)
    return d <= radii


def ancestors_closed(m):
    """Every kept node's parent is in the model (valid remapped index)."""
    return bool(np.all((m.parents == -1) | ((m.parents >= 0) & (m.parents < m.node_count))))


# --------------------------------------------------------------- hierarchy
def test_box_crop_counts_and_hierarchy(model):
    out, report = crop(model, BOX)
    out.validate()
    leaf = model.is_leaf
    hit = BOX.meets(model.centers[leaf], model.radii[leaf])
    assert report.leaves_after == out.is_leaf.sum() == hit.sum()
    assert 0 < report.leaves_after < report.leaves_before == leaf.sum()
    assert report.nodes_before == model.node_count and report.nodes_after == out.node_count
    # The leaves' test agrees with a dense sampling of the box (up to the
    # sampling step, about 0.03 of a side).
    brute = brute_meets(BOX, model.centers[leaf], model.radii[leaf])
    assert np.count_nonzero(hit != brute) <= 0.02 * leaf.sum()
    # The kept nodes are exactly the hit leaves and their ancestors, with their
    # own arrays (errors included) and the parent links remapped.
    keep = np.zeros(model.node_count, dtype=bool)
    for i in np.flatnonzero(leaf)[hit]:
        while i >= 0 and not keep[i]:
            keep[i] = True
            i = model.parents[i]
    idx = np.flatnonzero(keep)
    assert out.node_count == len(idx)
    for name in ("centers", "radii", "degrees", "coeffs", "errors"):
        assert np.array_equal(getattr(out, name), getattr(model, name)[idx]), name
    assert ancestors_closed(out)
    assert np.array_equal(idx[out.parents[out.parents >= 0]], model.parents[idx[out.parents >= 0]])
    assert np.all(out.parents < np.arange(out.node_count))  # parent before child still
    assert out.metadata["crop"][-1]["nodes_after"] == out.node_count
    assert out.metadata["crop"][-1]["region"]["type"] == "box"


def test_keep_and_remove_split_the_leaves(model):
    kept, a = crop(model, BOX)
    removed, b = crop(model, BOX, keep_inside=False)
    removed.validate()
    key = lambda m: {tuple(row) for row in np.round(m.centers[m.is_leaf], 12)}  # noqa: E731
    assert key(kept).isdisjoint(key(removed))
    assert len(key(kept) | key(removed)) == model.is_leaf.sum() == a.leaves_after + b.leaves_after
    assert b.mode == "remove"


def test_crops_chain_in_metadata(model):
    once, _ = crop(model, BOX)
    twice, _ = crop(once, BoxRegion.from_center_size((0.9, 0.35, 0.1), (0.5, 0.5, 0.5)))
    assert [c["nodes_after"] for c in twice.metadata["crop"]] == [once.node_count, twice.node_count]


# ------------------------------------------------------------------ meshes
def test_box_shaped_mesh_crops_as_the_box(model):
    mesh = BOX.as_mesh()
    for keep_inside in (True, False):
        a, _ = crop(model, BOX, keep_inside=keep_inside)
        b, rb = crop(model, MeshRegion(mesh.vertices, mesh.faces[:, ::-1]), keep_inside=keep_inside)  # inward
        assert np.array_equal(a.centers, b.centers) and np.array_equal(a.parents, b.parents)
        assert rb.region["type"] == "mesh"


def test_sheared_box_is_tested_as_its_mesh(model):
    m = BOX.matrix.copy()
    m[:3, :3] = m[:3, :3] @ np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    sheared = BoxRegion(m)
    leaf = model.is_leaf
    assert np.array_equal(sheared.meets(model.centers[leaf], model.radii[leaf]),
                          sheared.as_mesh().meets(model.centers[leaf], model.radii[leaf]))
    brute = brute_meets(sheared, model.centers[leaf], model.radii[leaf])
    assert np.count_nonzero(sheared.meets(model.centers[leaf], model.radii[leaf]) != brute) <= 0.02 * leaf.sum()


def winding_numbers(points, tri):
    """Generalised winding numbers, (P,) (van Oosterom and Strackee's solid
    angles, all pairs): the oracle for the grid-pruned ray parity."""
    a, b, c = (tri[None, :, k] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
           + np.einsum("pfi,pfi->pf", c, a) * lb)
    return np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)


def torus_mesh(n=24, m=12, major=1.0, minor=0.45):
    """A closed (non-convex, genus 1) triangle mesh of a torus."""
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    u, v = 2 * np.pi * i.ravel() / n, 2 * np.pi * j.ravel() / m
    verts = np.stack([(major + minor * np.cos(v)) * np.cos(u), (major + minor * np.cos(v)) * np.sin(u),
                      minor * np.sin(v)], axis=1)
    k = lambda a, b: (a % n) * m + (b % m)  # noqa: E731
    a, b = i.ravel(), j.ravel()
    quads = np.stack([k(a, b), k(a + 1, b), k(a + 1, b + 1), k(a, b + 1)], axis=1)
    return verts, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


@pytest.mark.parametrize("shape", ["box", "torus", "inward box"])
def test_ray_parity_matches_the_winding_number(shape):
    if shape == "torus":
        verts, faces = torus_mesh()
    else:
        mesh = BOX.as_mesh()
        verts, faces = mesh.vertices, mesh.faces if shape == "box" else mesh.faces[:, ::-1]
    rng = np.random.default_rng(3)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    pts = rng.uniform(lo - 0.2, hi + 0.2, (4000, 3))
    g = np.linspace(0, 1, 9)  # lattice points too: axis-aligned rows through edges and corners
    pts = np.vstack([pts, lo + (hi - lo) * np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)])
    w = winding_numbers(pts, verts[faces])
    pair_p, pair_t = np.repeat(np.arange(len(pts)), len(faces)), np.tile(np.arange(len(faces)), len(pts))
    dist = _squared_distance(pts[pair_p], verts[faces][pair_t]).reshape(len(pts), -1).min(axis=1)
    clear = dist > 1e-18  # not on the surface (where inside is the distance test's call)
    assert clear.mean() > 0.9
    assert np.array_equal(inside_mesh(pts, verts, faces)[clear], np.abs(w[clear]) > 0.5)
    assert 0.1 < np.mean(np.abs(w) > 0.5) < 0.9
    tiny = np.full(len(pts), 1e-3)  # deep inside: only the inside test sees it
    deep = clear & (np.abs(w) > 0.5)
    assert MeshRegion(verts, faces).meets(pts[deep], tiny[deep]).all()


def test_mesh_distance_reaches_spheres_outside():
    mesh = BoxRegion.from_center_size((0, 0, 0), (2, 2, 2)).as_mesh()
    centers = np.array([[1.5, 0, 0], [1.5, 1.5, 0], [1.5, 1.5, 1.5], [0, 0, 3], [0.3, -2.5, 0.2]])
    d = np.array([0.5, np.sqrt(0.5), np.sqrt(0.75), 2.0, 1.5])  # to a face, an edge, a corner, faces
    for k in range(len(d)):  # one at a time too: the grid then fits that radius alone
        one = centers[k:k + 1]
        assert mesh.meets(one, d[k:k + 1] + 1e-9)[0] and not mesh.meets(one, d[k:k + 1] - 1e-9)[0]
    assert np.array_equal(mesh.meets(centers, d + 1e-9), [True] * 5)
    assert np.array_equal(mesh.meets(centers, d - 1e-9), [False] * 5)
    # Two cubes 2 apart: spheres in the gap are inside the grid, not at its edge.
    left, right = (BoxRegion.from_center_size((x, 0, 0), (2, 2, 2)).as_mesh() for x in (-2.0, 2.0))
    pair = MeshRegion(np.vstack([left.vertices, right.vertices]), np.vstack([left.faces, right.faces + 8]))
    gap = np.array([[0.5, 0.0, 0.0], [-0.2, 0.3, 0.9], [0.0, 1.6, 0.0]])
    d = np.array([0.5, 0.8, np.hypot(1.0, 0.6)])
    assert pair.meets(gap, d + 1e-9).all() and not pair.meets(gap, d - 1e-9).any()
    rng = np.random.default_rng(1)  # many radii: the grid is sized by the largest
    c = rng.uniform(-3, 3, (3000, 3))
    r = rng.uniform(0.01, 1.0, 3000) ** 3
    outside = np.linalg.norm(np.maximum(np.abs(c) - 1.0, 0.0), axis=1)
    inside = np.all(np.abs(c) <= 1.0, axis=1)
    assert np.array_equal(mesh.meets(c, r), inside | (outside <= r))


def test_mesh_meets_matches_all_pairs_on_a_torus():
    verts, faces = torus_mesh()
    rng = np.random.default_rng(5)
    c = rng.uniform(-1.8, 1.8, (2500, 3)) * (1, 1, 0.5)
    r = 0.02 + 0.3 * rng.uniform(0, 1, 2500) ** 4  # mostly small, a few large: a coarse grid for the few
    pair_p, pair_t = np.repeat(np.arange(len(c)), len(faces)), np.tile(np.arange(len(faces)), len(c))
    dist = np.sqrt(_squared_distance(c[pair_p], verts[faces][pair_t]).reshape(len(c), -1).min(axis=1))
    want = (np.abs(winding_numbers(c, verts[faces])) > 0.5) | (dist <= r)
    assert 0.2 < want.mean() < 0.8
    assert np.array_equal(MeshRegion(verts, faces).meets(c, r), want)


# ------------------------------------------------------------------ render
def test_cropped_model_renders_only_inside_the_box(model):
    out, _ = crop(model, BOX)
    lo, hi = model.bounds(leaves_only=True)
    center = 0.5 * (lo + hi)
    camera = Camera.framing(center, float(0.5 * np.linalg.norm(hi - lo)), 160, 160, direction=(0.3, -0.5, -1.0))
    full = api.render(model, camera)
    img = api.render(out, camera)
    assert 0 < img["mask"].sum() < full["mask"].sum()
    pos = img["position"][img["mask"]].astype(np.float64)
    local = (pos - BOX.matrix[:3, 3]) @ (BOX.matrix[:3, :3] / np.linalg.norm(BOX.matrix[:3, :3], axis=0))
    half = np.linalg.norm(BOX.matrix[:3, :3], axis=0)
    outside = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)
    # A kept support meets the box, so its surface lies within its diameter
    # of the box; every surface pixel also lies in a kept leaf's support.
    grow = 2.0 * out.radii[out.is_leaf].max()
    assert outside.max() <= grow + 1e-4
    leaf = out.is_leaf
    gap = (np.linalg.norm(pos[:, None] - out.centers[leaf][None], axis=2) - out.radii[leaf]).min(axis=1)
    assert gap.max() <= 1e-4
    # ... and the crop did cut: the full model draws surface far past the box.
    pos_full = full["position"][full["mask"]].astype(np.float64)
    local_full = (pos_full - BOX.matrix[:3, 3]) @ (BOX.matrix[:3, :3] / half)
    assert np.linalg.norm(np.maximum(np.abs(local_full) - half, 0.0), axis=1).max() > 1.5 * grow


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("matrix, words", [
    (np.eye(3), "4x4"),
    (np.diag([1.0, 1.0, 0.0, 1.0]), "flat"),
    (np.full((4, 4), np.nan), "non-finite"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]], dtype=float), "last row"),
    ("box", "not numbers"),
])
def test_bad_boxes_are_refused(model, matrix, words):
    with pytest.raises(SlimInputError, match=words):
        crop(model, matrix)


def test_bad_meshes_are_refused():
    mesh = BOX.as_mesh()
    with pytest.raises(SlimInputError, match="not closed"):
        MeshRegion(mesh.vertices, mesh.faces[:-1])
    with pytest.raises(SlimInputError, match="outside"):
        MeshRegion(mesh.vertices, mesh.faces + 8)
    flat = mesh.vertices.copy()
    flat[:, 2] = 0.0
    with pytest.raises(SlimInputError, match="no volume"):
        MeshRegion(flat, mesh.faces)
    with pytest.raises(SlimInputError, match="size"):
        BoxRegion.from_center_size((0, 0, 0), (1, 0, 1))


def test_empty_results_are_refused(model):
    far = BoxRegion.from_center_size((10, 10, 10), (1, 1, 1))
    with pytest.raises(SlimInputError, match="nothing would be left"):
        crop(model, far)
    everything = BoxRegion.from_center_size((0, 0, 0), (10, 10, 10))
    with pytest.raises(SlimInputError, match="nothing would be left"):
        crop(model, everything, keep_inside=False)
    assert crop(model, everything)[0].node_count == model.node_count


# --------------------------------------------------------------------- CLI
@pytest.fixture
def cli(capsys):
    def run(*argv):
        try:
            code = cli_main.main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
        out, err = capsys.readouterr()
        return code, out, err

    return run


def test_cli_box_and_mesh(cli, tmp_path):
    source = load_model(TORUS)
    box = BoxRegion.from_center_size((1.0, 0.0, 0.0), (1.0, 1.2, 1.0))
    out = tmp_path / "cut.slim"
    code, text, err = cli("crop", TORUS, "-o", out, "--box", 1.0, 0.0, 0.0, 1.0, 1.2, 1.0)
    assert code == 0, err
    got = load_model(out)
    want, report = crop(source, box)
    assert np.array_equal(got.centers, want.centers) and np.array_equal(got.parents, want.parents)
    assert f"{report.nodes_after:,} of {report.nodes_before:,} nodes" in text

    region = tmp_path / "region.ply"
    write_mesh(region, box.as_mesh().vertices, box.as_mesh().faces)
    code, text, err = cli("crop", TORUS, "-o", tmp_path / "rest.slim", "--mesh", region, "--remove")
    assert code == 0, err
    rest = load_model(tmp_path / "rest.slim")
    assert rest.is_leaf.sum() + got.is_leaf.sum() == source.is_leaf.sum()
    assert rest.metadata["crop"][-1]["mode"] == "remove"


def test_cli_errors_are_one_line_and_write_nothing(cli, tmp_path):
    out = tmp_path / "cut.slim"
    code, _, err = cli("crop", TORUS, "-o", out, "--box", 50, 50, 50, 1, 1, 1)
    assert code == 1 and "nothing would be left" in err and "Traceback" not in err
    code, _, err = cli("crop", TORUS, "-o", out, "--box", 0, 0, 0, 1, -1, 1)
    assert code == 1 and "size" in err
    open_mesh = tmp_path / "open.ply"
    box = BOX.as_mesh()
    write_mesh(open_mesh, box.vertices, box.faces[:-2])
    code, _, err = cli("crop", TORUS, "-o", out, "--mesh", open_mesh)
    assert code == 1 and "not closed" in err and "open.ply" in err
    code, _, err = cli("crop", TORUS, "-o", out)
    assert code == 2 and "--box" in err
    code, _, err = cli("crop", TORUS, "-o", tmp_path / "cut.txt", "--box", 0, 0, 0, 1, 1, 1)
    assert code == 2
    assert not out.exists() and list(tmp_path.iterdir()) == [open_mesh]
    save_model(load_model(TORUS), out)  # an existing file survives a refused crop
    before = out.read_bytes()
    assert cli("crop", TORUS, "-o", out, "--box", 50, 50, 50, 1, 1, 1)[0] == 1
    assert out.read_bytes() == before
