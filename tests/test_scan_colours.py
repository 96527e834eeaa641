"""Scan colours (issue 15): a scan's vertex colours give every node a
colour (core/fit/colours.py), blended with the normals' partition-of-unity
weights (core/model/colours.py) by the reference ray caster and the render
mesh, kept by .slim 1.1 (docs/FORMAT.md), crop, tiled fits and the CLI;
files without colours stay byte for byte what they were."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from slim_addon import api
from slim_addon.cli.main import main
from slim_addon.core.errors import SlimFormatError, SlimInputError, SlimValidationError
from slim_addon.core.fit.pipeline import fit_points
from slim_addon.core.formats import scan_io, scan_stream, slim
from slim_addon.core.formats.image import read_png
from slim_addon.core.model.colours import linear_to_srgb, srgb_to_linear
from slim_addon.core.model.crop import BoxRegion, crop

SAMPLES = Path(__file__).resolve().parent.parent / "sample_models"
RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


def torus_scan(n: int = 8000, seed: int = 1):
    """Points, normals of a torus in the xy plane; red where x < 0, blue where x > 0."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    big, small = 1.0, 0.35
    p = np.stack([(big + small * np.cos(v)) * np.cos(u), (big + small * np.cos(v)) * np.sin(u),
                  small * np.sin(v)], axis=1)
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    colors = np.where(p[:, :1] < 0, [RED], [BLUE])
    return p, nrm, colors


@pytest.fixture(scope="module")
def coloured():
    p, nrm, col = torus_scan()
    return fit_points(p, nrm, colors=col)


def sides(x: np.ndarray, colors: np.ndarray, margin: float):
    """Colours on the left (x < -margin) and the right (x > margin)."""
    return colors[x < -margin], colors[x > margin]


def is_red(c: np.ndarray) -> np.ndarray:
    return (c[:, 0] > 2 * c[:, 2] + 0.05) & (c[:, 0] > 2 * c[:, 1] + 0.05)


def is_blue(c: np.ndarray) -> np.ndarray:
    return (c[:, 2] > 2 * c[:, 0] + 0.05) & (c[:, 2] > 2 * c[:, 1] + 0.05)


# ------------------------------------------------------------------ fit
def test_every_node_gets_a_colour_red_on_the_left_blue_on_the_right(coloured):
    m = coloured
    assert m.colors is not None and m.colors.shape == (m.node_count, 3)
    assert m.node_count > 50 and (~m.is_leaf).sum() > 5  # inner nodes too (LOD cuts)
    leaf = m.is_leaf
    left, right = sides(m.centers[leaf, 0], m.colors[leaf], 0.3)
    assert len(left) > 10 and len(right) > 10
    assert np.all(np.abs(left - RED).max(axis=1) < 0.02)
    assert np.all(np.abs(right - BLUE).max(axis=1) < 0.02)
    # A node straddling x = 0 mixes both, weighted towards its centre's side.
    root = np.flatnonzero(m.parents < 0)[0]
    assert 0.2 < m.colors[root, 0] < 0.8 and abs(m.colors[root].sum() - 1.0) < 1e-9


def test_the_robust_mean_ignores_a_few_stray_colours():
    p, nrm, col = torus_scan()
    stray = np.random.default_rng(3).choice(np.flatnonzero(p[:, 0] > 0), 40, replace=False)
    col = col.copy()
    col[stray] = (0.0, 1.0, 0.0)  # green specks in the blue half
    m = fit_points(p, nrm, colors=col)
    leaf = m.is_leaf
    _, right = sides(m.centers[leaf, 0], m.colors[leaf], 0.3)
    assert np.median(right[:, 1]) < 0.01 and right[:, 1].max() < 0.25


def test_a_scan_without_colours_gives_a_model_without_colours():
    p, nrm, _ = torus_scan(3000)
    assert fit_points(p, nrm).colors is None


def test_a_tiled_fit_colours_every_node_from_the_whole_scan():
    p, nrm, col = torus_scan(6000)
    m = api.fit(scan_io.scan_from_arrays(p, nrm, None, col), tile_points=1500, workers=1)
    assert m.metadata["fit"]["tiles"]["count"] > 1
    assert m.colors.shape == (m.node_count, 3)
    leaf = m.is_leaf
    left, right = sides(m.centers[leaf, 0], m.colors[leaf], 0.3)
    assert is_red(left).all() and is_blue(right).all()


# -------------------------------------------------------------- .slim 1.1
def test_slim_round_trip_is_exact(coloured, tmp_path):
    path = tmp_path / "c.slim"
    api.save(coloured, path)
    back = api.load(path)
    assert back.colors.tobytes() == coloured.colors.tobytes()
    header = json.loads(path.read_bytes()[24:24 + struct.unpack_from("<I", path.read_bytes(), 12)[0]])
    assert header["format_version"] == [1, 1]
    assert [e["name"] for e in header["arrays"]][-1] == "colors"
    assert slim.encode(back) == path.read_bytes()


def test_files_without_colours_are_byte_identical_to_the_old_writer(coloured):
    plain = coloured.copy()
    plain.colors = None
    data = slim.encode(plain)
    assert b"colors" not in data and json.loads(data[24:24 + struct.unpack_from("<I", data, 12)[0]])[
        "format_version"] == [1, 0]
    # The committed samples were written before colours existed: same bytes.
    for path in sorted(SAMPLES.glob("*.slim")):
        model = api.load(path)
        assert model.colors is None
        assert slim.encode(model) == path.read_bytes(), path.name


def _repack(data: bytes, edit_header=None, edit_payload=None) -> bytes:
    header_len = struct.unpack_from("<I", data, 12)[0]
    header = json.loads(data[24:24 + header_len])
    start = (24 + header_len + 7) // 8 * 8
    payload = bytearray(data[start:])
    if edit_header:
        edit_header(header)
    if edit_payload:
        edit_payload(header, payload)
    return slim.pack(header, bytes(payload))


def _colour_entry(header: dict) -> dict:
    return next(e for e in header["arrays"] if e["name"] == "colors")


def test_malformed_colours_give_a_clear_format_error(coloured):
    data = slim.encode(coloured)
    n = coloured.node_count

    def short(h):
        _colour_entry(h).update(shape=[n - 1, 3], nbytes=(n - 1) * 24)

    with pytest.raises(SlimFormatError, match=r"array 'colors' has shape \[%d, 3\], expected \[%d, 3\]" % (n - 1, n)):
        slim.decode(_repack(data, short), "c.slim")

    def nan(h, payload):
        struct.pack_into("<d", payload, _colour_entry(h)["offset"] + 8 * 3 * 5 + 8, float("nan"))

    with pytest.raises(SlimFormatError, match=r"c.slim: invalid model: node 5: field 'colors' is not finite"):
        slim.decode(_repack(data, edit_payload=nan), "c.slim")

    def too_bright(h, payload):
        struct.pack_into("<d", payload, _colour_entry(h)["offset"], 2.0)

    with pytest.raises(SlimFormatError, match=r"node 0: field 'colors' must be linear RGB in \[0, 1\]"):
        slim.decode(_repack(data, edit_payload=too_bright), "c.slim")

    with pytest.raises(SlimFormatError, match=r"array 'colors' has dtype '<f4'"):
        slim.decode(_repack(data, lambda h: _colour_entry(h).update(dtype="<f4")), "c.slim")


def test_the_model_refuses_colours_of_the_wrong_shape(coloured):
    bad = coloured.copy()
    bad.colors = bad.colors[:-1]
    with pytest.raises(SlimValidationError, match="field 'colors' has shape"):
        bad.validate()


def test_slim2t_export_says_it_drops_the_colours(coloured, tmp_path):
    quadric, _ = api.reduce_cubics(coloured)
    warnings = api.save(quadric, tmp_path / "c.slim2t")
    assert any("no colours" in w and f"{coloured.node_count} node colours" in w for w in warnings)
    assert api.load(tmp_path / "c.slim2t").colors is None


def test_crop_keeps_the_colours_of_the_kept_nodes(coloured):
    out, _ = crop(coloured, BoxRegion.from_center_size((-1.0, 0.0, 0.0), (1.2, 2.6, 1.0)))
    assert out.colors.shape == (out.node_count, 3)
    leaf = out.is_leaf
    left, _ = sides(out.centers[leaf, 0], out.colors[leaf], 0.3)
    assert len(left) > 5 and is_red(left).all()


# ---------------------------------------------------------------- drawing
def test_cli_render_shows_red_on_the_left_and_blue_on_the_right(coloured, tmp_path, capsys):
    model_path = tmp_path / "c.slim"
    api.save(coloured, model_path)
    out = tmp_path / "c.png"
    assert main(["render", str(model_path), "-o", str(out), "--size", "96", "96"]) == 0
    img = read_png(out).astype(np.float64) / 255.0
    hit = img[..., 3] > 0
    left, right = img[:, :40][hit[:, :40]], img[:, 56:][hit[:, 56:]]
    assert len(left) > 200 and len(right) > 200
    assert is_red(left).mean() > 0.97 and is_blue(right).mean() > 0.97
    plain = tmp_path / "p.png"
    assert main(["render", str(model_path), "-o", str(plain), "--size", "96", "96", "--no-colors"]) == 0
    grey = read_png(plain).astype(np.float64)[..., :3][hit]
    assert np.abs(grey[:, 0] - grey[:, 1]).max() <= 1 and not is_red(grey / 255).any()


def test_the_ray_caster_blends_colours_with_the_normals_weights(coloured):
    """A lone node's pixels take its own colour; two nodes' pixels a blend
    between theirs."""
    buffers = api.render(coloured, size=(64, 64))
    hit = buffers["mask"]
    lit = buffers["color"][..., :3][hit]
    # Straight across x = 0 the pixels are mixtures: red and blue, no green.
    assert np.all(lit[:, 1] <= np.maximum(lit[:, 0], lit[:, 2]) + 1e-6)
    solo = coloured.copy()
    solo.colors = np.tile([0.5, 0.25, 0.0], (solo.node_count, 1))
    flat = api.render(solo, size=(64, 64))["color"][..., :3][hit].astype(np.float64)
    ratio = flat[:, 1] / np.maximum(flat[:, 0], 1e-9)  # the lighting scales both channels alike
    assert np.median(ratio) == pytest.approx(linear_to_srgb(0.25) / linear_to_srgb(0.5), abs=0.03)


def test_render_mesh_vertex_colours_are_red_and_blue_by_side(coloured):
    mesh = api.render_mesh(coloured, 0.04)
    assert mesh.colors.shape == mesh.vertices.shape and not mesh.colors.flags.writeable
    left, right = sides(mesh.vertices[:, 0], mesh.colors, 0.25)
    assert is_red(left).all() and is_blue(right).all()
    plain = coloured.copy()
    plain.colors = None
    assert api.render_mesh(plain, 0.08).colors is None


# ---------------------------------------------------------------- readers
def _write_ply(path: Path, points, colours, kind: str, binary: bool) -> None:
    n = len(points)
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {n}\n"
            "property double x\nproperty double y\nproperty double z\n"
            + "".join(f"property {kind} {c}\n" for c in ("red", "green", "blue", "alpha"))
            + "end_header\n")
    if binary:
        dt = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
                      + [(c, "<u1" if kind == "uchar" else "<f4") for c in ("red", "green", "blue", "alpha")])
        rec = np.zeros(n, dt)
        for k, a in enumerate("xyz"):
            rec[a] = points[:, k]
        for k, c in enumerate(("red", "green", "blue", "alpha")):
            rec[c] = colours[:, k]
        path.write_bytes(head.encode() + rec.tobytes())
    else:
        rows = [" ".join([*(repr(float(v)) for v in p), *(str(int(v)) if kind == "uchar" else repr(float(v))
                                                          for v in c)])
                for p, c in zip(points, colours)]
        path.write_text(head + "\n".join(rows) + "\n")


@pytest.mark.parametrize("kind,binary", [("uchar", False), ("uchar", True), ("float", True)])
def test_ply_colours_are_read_and_decoded_to_linear(tmp_path, kind, binary):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    raw = rng.integers(0, 256, size=(50, 4))
    values = raw if kind == "uchar" else raw / 255.0
    path = tmp_path / f"c_{kind}_{binary}.ply"
    _write_ply(path, pts, values, kind, binary)
    scan = scan_io.load_scan(path)
    assert scan.colors is not None and scan.colors.shape == (50, 3)
    np.testing.assert_allclose(scan.colors, srgb_to_linear(raw[:, :3] / 255.0), atol=1e-6)


def test_streamed_binary_ply_colours_match_the_in_memory_reader(tmp_path, monkeypatch):
    rng = np.random.default_rng(4)
    pts, raw = rng.normal(size=(300, 3)), rng.integers(0, 256, size=(300, 4))
    path = tmp_path / "big.ply"
    _write_ply(path, pts, raw, "uchar", True)
    small = scan_io.load_scan(path)
    monkeypatch.setattr(scan_stream, "STREAM_BYTES", 100)
    monkeypatch.setattr(scan_stream, "CHUNK_POINTS", 64)
    streamed = scan_io.load_scan(path)
    assert streamed.colors.tobytes() == small.colors.tobytes()
    # The points-and-normals entry point the benchmarks use is unchanged.
    points, normals = scan_stream.read_binary_ply(path, scan_stream.binary_ply_layout(path))
    assert normals is None and points.shape == (300, 3)


@pytest.mark.parametrize("layout", ["xyzrgb", "pts", "xyz_normals_rgb", "unit_floats"])
def test_text_colour_columns(tmp_path, layout, monkeypatch):
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(40, 3))
    raw = rng.integers(0, 256, size=(40, 3))
    nrm = rng.normal(size=(40, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cols = {"xyzrgb": [pts, raw], "pts": [pts, rng.uniform(-2000, 2000, (40, 1)), raw],
            "xyz_normals_rgb": [pts, nrm, raw], "unit_floats": [pts, raw / 255.0]}[layout]
    table = np.hstack(cols)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in table) + "\n"
    if layout == "pts":
        text = "40\n" + text
    path = tmp_path / f"c.{'pts' if layout == 'pts' else 'xyz'}"
    path.write_text(text)
    expected = srgb_to_linear(raw / 255.0)
    for stream in (False, True):
        if stream:
            monkeypatch.setattr(scan_stream, "STREAM_BYTES", 10)
        scan = scan_io.load_scan(path)
        np.testing.assert_allclose(scan.colors, expected, atol=1e-12, err_msg=f"{layout} stream={stream}")
        assert (scan.normals is not None) == (layout == "xyz_normals_rgb")


def test_text_columns_that_are_not_colours_are_ignored(tmp_path):
    rng = np.random.default_rng(6)
    table = np.hstack([rng.normal(size=(30, 3)), rng.uniform(0, 1000, (30, 3))])  # not 0-255 integers
    path = tmp_path / "i.xyz"
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in table) + "\n")
    assert scan_io.load_scan(path).colors is None


def test_bad_colour_arrays_are_refused_with_a_clear_error():
    pts = np.random.default_rng(7).normal(size=(10, 3))
    with pytest.raises(SlimInputError, match=r"colours must be an \(N, 3\) or \(N, 4\) array for 10 points"):
        scan_io.scan_from_arrays(pts, colors=np.zeros((9, 3)))
    bad = np.zeros((10, 3))
    bad[4, 1] = np.nan
    with pytest.raises(SlimInputError, match=r"1 point colour\(s\) are not finite \(first: point 4\)"):
        scan_io.scan_from_arrays(pts, colors=bad)
    with pytest.raises(SlimInputError, match=r"linear RGB in \[0, 1\]; point 0"):
        scan_io.scan_from_arrays(pts, colors=np.full((10, 3), 255.0))


def test_cleaning_keeps_each_point_with_its_colour():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], dtype=float)
    col = np.array([[0.1] * 3, [0.2] * 3, [0.3] * 3, [0.4] * 3, [0.5] * 3])
    scan = scan_io.scan_from_arrays(pts, colors=col)
    np.testing.assert_array_equal(scan.colors[:, 0], [0.1, 0.2, 0.5])


def test_srgb_curves_are_inverse():
    x = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    assert srgb_to_linear(0.5) == pytest.approx(0.21404, abs=1e-5)


def test_the_blend_uses_the_partition_of_unity_weights():
    """Two supports, red at x = 0 and blue at x = 1 (radius 1): at x = 0.25
    the colour is (w0 red + w1 blue) / (w0 + w1), w = (1 - rho^2)^2; a point
    outside both takes the grown supports' blend, never black."""
    from slim_addon.core.model.colours import blend_at_points

    centers, radii = np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.ones(2)
    colours = np.array([RED, BLUE])
    got = blend_at_points(np.array([[0.25, 0, 0], [0.5, 0.0, 0.0], [-1.5, 0, 0]]), centers, radii, colours)
    w0, w1 = (1 - 0.25 ** 2) ** 2, (1 - 0.75 ** 2) ** 2
    np.testing.assert_allclose(got[0], [w0 / (w0 + w1), 0, w1 / (w0 + w1)], atol=1e-12)
    np.testing.assert_allclose(got[1], [0.5, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(got[2], RED, atol=1e-12)


def test_cli_fit_of_a_coloured_ply_and_info(tmp_path, capsys):
    p, nrm, col = torus_scan(5000)
    ply = tmp_path / "scan.ply"
    raw = np.hstack([np.round(linear_to_srgb(col) * 255), np.full((len(p), 1), 255)])
    _write_ply(ply, p, raw, "uchar", True)
    out = tmp_path / "fit.slim"
    assert main(["fit", str(ply), "-o", str(out), "-q"]) == 0
    assert "node colours from the scan's vertex colours" in capsys.readouterr().out
    model = api.load(out)
    leaf = model.is_leaf
    left, right = sides(model.centers[leaf, 0], model.colors[leaf], 0.3)
    assert is_red(left).all() and is_blue(right).all()
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["colors"] is True
    assert main(["info", str(SAMPLES / "torus.slim")]) == 0
    assert "colours no" in capsys.readouterr().out


def test_an_lod_cut_draws_the_inner_nodes_colours(coloured, tmp_path, capsys):
    model_path = tmp_path / "c.slim"
    api.save(coloured, model_path)
    out = tmp_path / "lod.png"
    # No cost bound: at 96x96 the inner nodes' billboards cost more than the
    # leaves', and this is about their colours.
    assert main(["render", str(model_path), "-o", str(out), "--size", "96", "96", "--lod", "--lod-mode", "radius",
                 "--lod-pixels", "40", "--no-lod-cost"]) == 0
    drawn = int(capsys.readouterr().out.split(" surface pixels, ")[1].split(" of ")[0])
    assert drawn < int(coloured.is_leaf.sum())  # inner nodes stand in for leaves
    img = read_png(out).astype(np.float64) / 255.0
    hit = img[..., 3] > 0
    left, right = img[:, :30][hit[:, :30]], img[:, 66:][hit[:, 66:]]
    assert is_red(left).mean() > 0.9 and is_blue(right).mean() > 0.9
