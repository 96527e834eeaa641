"""`python -m slim_addon render` and the PNG writer/reader (core/image.py)."""

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from slim_addon.cli.main import main
from slim_addon.core.errors import SlimFormatError, SlimInputError
from slim_addon.core.formats.image import decode_png, encode_png, read_png, write_png
from slim_addon.core.formats.model_io import save_model
from slim_addon.core.model import SlimModel

REPO = Path(__file__).resolve().parents[1]


def sphere_model(center=(0.0, 0.0, 0.0), radius=1.0):
    """One quadric node whose zero set is the sphere (node radius 1.5 r)."""
    k = np.zeros((1, 20))
    k[0, 0] = -1.0 / 1.5 ** 2
    k[0, 4:7] = 1.0
    return SlimModel(np.array([center], float), [1.5 * radius], [2], k)


@pytest.fixture
def model_path(tmp_path):
    path = tmp_path / "sphere.slim"
    save_model(sphere_model(), path)
    return path


def run_cli(*args):
    return main(["render", *map(str, args)])


# ---------------------------------------------------------------- contract
def test_render_writes_png_buffers_and_stats(model_path, tmp_path, capsys):
    png, npz, stats = tmp_path / "out.png", tmp_path / "out.npz", tmp_path / "stats.json"
    assert run_cli(model_path, "-o", png, "--size", 64, 48, "--buffers", npz, "--stats", stats) == 0
    assert "out.png" in capsys.readouterr().out
    image = read_png(png)
    assert image.shape == (48, 64, 4) and image.dtype == np.uint8
    with np.load(npz) as data:
        assert set(data.files) == {"mask", "depth", "position", "normal", "color", "weight"}
        shapes = {"mask": (48, 64), "depth": (48, 64), "position": (48, 64, 3), "normal": (48, 64, 3),
                  "color": (48, 64, 4), "weight": (48, 64)}
        for key, shape in shapes.items():
            assert data[key].shape == shape, key
            assert data[key].dtype == (np.bool_ if key == "mask" else np.float32), key
        mask, color = data["mask"], data["color"]
        assert 0 < mask.sum() < mask.size
        assert np.all(np.isinf(data["depth"][~mask])) and np.all(np.isfinite(data["depth"][mask]))
        np.testing.assert_array_equal(image[..., 3] == 255, mask)
        np.testing.assert_array_equal(image, np.round(np.clip(color, 0, 1) * 255).astype(np.uint8))
        # the default camera frames the unit sphere: positions on it
        np.testing.assert_allclose(np.linalg.norm(data["position"][mask], axis=1), 1.0, atol=1e-5)
    info = json.loads(stats.read_text())
    assert {"nodes", "drawn_nodes", "ms_total", "pairs"} <= set(info)
    assert info["nodes"] == 1 and info["drawn_nodes"] == 1 and info["pairs"] > 0 and info["ms_total"] > 0


def test_rows_start_at_the_top_of_the_image(tmp_path):
    model = tmp_path / "high.slim"
    save_model(sphere_model(center=(0.0, 1.2, 0.0), radius=0.5), model)
    camera = tmp_path / "cam.json"
    camera.write_text(json.dumps({"projection": "orthographic", "eye": [0, 0, 5], "target": [0, 0, 0],
                                  "up": [0, 1, 0], "ortho_height": 4.0, "near": 0.1, "far": 20}))
    npz = tmp_path / "b.npz"
    assert run_cli(model, "-o", tmp_path / "i.png", "--size", 40, 40, "--camera", camera, "--buffers", npz,
                   "--shading", "normal") == 0
    with np.load(npz) as data:
        rows = np.nonzero(data["mask"].any(axis=1))[0]
        assert rows.size and rows.max() < 20  # upper half only
        top = data["normal"][data["mask"]][:, 1]
        assert np.all(data["position"][data["mask"]][:, 1] > 0.6)
        # normal shading: rgb = 0.5 + 0.5 n
        np.testing.assert_allclose(data["color"][data["mask"]][:, 1], 0.5 + 0.5 * top, atol=1e-6)


def test_solid_shading_is_blenders_default_studio_light(model_path, tmp_path):
    """--shading solid: Blender's Studio lighting (Default studio light) on
    the ray caster's normals, seen along the central ray's camera frame."""
    from slim_addon.core.defaults import BASE_COLOR
    from slim_addon.core.render.solid_light import default_lighting, shade_solid

    npz = tmp_path / "b.npz"
    assert run_cli(model_path, "-o", tmp_path / "i.png", "--size", 32, 32, "--buffers", npz,
                   "--shading", "solid", "--camera", _front_camera(tmp_path)) == 0
    with np.load(npz) as data:
        mask = data["mask"]
        normals = data["normal"][mask]  # orthographic, looking down -z: camera space = model space
        want = shade_solid(normals, np.array([0.0, 0.0, 1.0]), BASE_COLOR, default_lighting())
        np.testing.assert_allclose(data["color"][mask][:, :3], want, atol=1e-6)  # float32 buffers


def _front_camera(tmp_path):
    camera = tmp_path / "front.json"
    camera.write_text(json.dumps({"projection": "orthographic", "eye": [0, 0, 5], "target": [0, 0, 0],
                                  "up": [0, 1, 0], "ortho_height": 3.0, "near": 0.1, "far": 20}))
    return camera


def test_gpu_backend_missing_is_one_clean_error(model_path, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "slim_addon.blender.gpu_backend", None)  # import fails
    code = run_cli(model_path, "-o", tmp_path / "g.png", "--backend", "gpu", "--size", 8, 8)
    err = capsys.readouterr().err
    assert code == 1 and "gpu backend" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "g.png").exists()


# -------------------------------------------------------------- bad input
@pytest.mark.parametrize("args", [
    [],                                       # no model, no -o
    ["MODEL"],                                # no -o
    ["MODEL", "-o", "x.jpg"],                 # not a PNG name
    ["MODEL", "-o", "x.png", "--size", "0", "10"],
    ["MODEL", "-o", "x.png", "--size", "ten", "10"],
    ["MODEL", "-o", "x.png", "--size", "10"],
    ["MODEL", "-o", "x.png", "--backend", "cuda"],
    ["MODEL", "-o", "x.png", "--shading", "matte"],
    ["MODEL", "-o", "x.png", "--buffers", "b.txt"],
    ["MODEL", "-o", "x.png", "--repeat", "0"],
    ["MODEL", "-o", "x.png", "--repeat", "two"],
])
def test_bad_arguments_exit_2(args, model_path, tmp_path, capsys):
    args = [str(model_path) if a == "MODEL" else (str(tmp_path / a) if a.endswith((".png", ".jpg")) else a)
            for a in args]
    with pytest.raises(SystemExit) as exc:
        main(["render", *args])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_repeat_needs_the_gpu_backend(model_path, tmp_path, capsys):
    code = run_cli(model_path, "-o", tmp_path / "r.png", "--size", 8, 8, "--repeat", 3)
    err = capsys.readouterr().err
    assert code == 1 and "--backend gpu" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.png").exists()


def write_bad_camera(tmp_path):
    path = tmp_path / "bad_cam.json"
    path.write_text('{"projection": "fisheye"}')
    return path


@pytest.mark.parametrize("case", ["missing model", "corrupt model", "bad extension", "bad camera",
                                  "camera not json", "no output folder"])
def test_bad_files_exit_1_with_one_line(case, model_path, tmp_path, capsys):
    png = tmp_path / "o.png"
    args = [model_path, "-o", png, "--size", 16, 16]
    if case == "missing model":
        args[0] = tmp_path / "nope.slim"
    elif case == "corrupt model":
        bad = tmp_path / "bad.slim"
        bad.write_bytes(model_path.read_bytes()[:40])
        args[0] = bad
    elif case == "bad extension":
        args[0] = tmp_path / "model.obj"
        args[0].write_text("v 0 0 0\n")
    elif case == "bad camera":
        args += ["--camera", write_bad_camera(tmp_path)]
    elif case == "camera not json":
        (tmp_path / "c.json").write_text("{not json")
        args += ["--camera", tmp_path / "c.json"]
    elif case == "no output folder":
        args[2] = png = tmp_path / "missing" / "o.png"
    assert run_cli(*args) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error") and len(err.splitlines()) == 1
    assert not png.exists()


def test_cli_subprocess_exit_codes(model_path, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "slim_addon", "render", str(model_path), "-o",
                         str(tmp_path / "s.png"), "--size", "24", "16"], cwd=REPO, capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert read_png(tmp_path / "s.png").shape == (16, 24, 4)
    bad = subprocess.run([sys.executable, "-m", "slim_addon", "render", str(tmp_path / "none.slim"), "-o",
                          str(tmp_path / "t.png")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1
    assert "Traceback" not in bad.stderr


# -------------------------------------------------------------------- PNG
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_png_round_trip(tmp_path, channels):
    rng = np.random.default_rng(channels)
    image = rng.integers(0, 256, (17, 23, channels), dtype=np.uint8)
    write_png(tmp_path / "a.png", image)
    back = read_png(tmp_path / "a.png")
    np.testing.assert_array_equal(back, image)
    assert list(tmp_path.iterdir()) == [tmp_path / "a.png"]  # no temp file left


def test_png_from_floats_rounds_and_clips(tmp_path):
    image = np.array([[[0.0, 0.5, 1.0], [-1.0, 2.0, np.nan]]])
    write_png(tmp_path / "f.png", image)
    np.testing.assert_array_equal(read_png(tmp_path / "f.png"), [[[0, 128, 255], [0, 255, 0]]])


def test_png_is_readable_by_an_independent_decoder(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (31, 19, 4), dtype=np.uint8)
    write_png(tmp_path / "p.png", image)
    with Image.open(tmp_path / "p.png") as im:
        np.testing.assert_array_equal(np.asarray(im.convert("RGBA")), image)
    # and we read PIL's files (it picks Sub/Average/Paeth filters per row)
    smooth = np.clip(np.add.outer(np.arange(40), np.arange(50))[..., None] * [3, 2, 1], 0, 255).astype(np.uint8)
    Image.fromarray(smooth, "RGB").save(tmp_path / "pil.png", optimize=True)
    np.testing.assert_array_equal(read_png(tmp_path / "pil.png"), smooth)


def filtered_png(rows, filters, channels):
    """A PNG of raw scanlines with the given filter bytes (already filtered)."""
    h, w = rows.shape[0], rows.shape[1] // channels
    raw = np.concatenate([np.array(filters, np.uint8)[:, None], rows], axis=1)
    head = encode_png(np.zeros((h, w, channels), np.uint8))[:8 + 25]  # signature + IHDR
    return head + png_chunk(b"IDAT", zlib.compress(raw.tobytes())) + png_chunk(b"IEND", b"")


def png_chunk(kind, body):
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def test_png_reader_undoes_every_filter():
    # hand-filtered rows of a known image, one filter type per row
    image = np.arange(5 * 12, dtype=np.int64).reshape(5, 12) * 7 % 256
    bpp = 3
    filt = np.zeros_like(image)
    for y, kind in enumerate([0, 1, 2, 3, 4]):
        prev = image[y - 1] if y else np.zeros(12, np.int64)
        for i in range(12):
            a = image[y, i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if kind == 0:
                pred = 0
            elif kind == 1:
                pred = a
            elif kind == 2:
                pred = b
            elif kind == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            filt[y, i] = (image[y, i] - pred) % 256
    blob = filtered_png(filt.astype(np.uint8), [0, 1, 2, 3, 4], bpp)
    np.testing.assert_array_equal(decode_png(blob).reshape(5, 12), image)


@pytest.mark.parametrize("damage", ["signature", "crc", "truncated", "idat", "depth"])
def test_png_reader_rejects_bad_files(damage):
    blob = bytearray(encode_png(np.zeros((4, 4, 3), np.uint8)))
    if damage == "signature":
        blob[0] = 0
    elif damage == "crc":
        blob[20] ^= 1  # inside IHDR
    elif damage == "truncated":
        blob = blob[:40]
    elif damage == "idat":
        blob = blob[:blob.index(b"IDAT") - 4] + png_chunk(b"IDAT", b"garbage") + blob[-12:]
    elif damage == "depth":
        blob = blob[:8] + png_chunk(b"IHDR", struct.pack(">IIBBBBB", 4, 4, 16, 2, 0, 0, 0)) + blob[33:]
    with pytest.raises(SlimFormatError):
        decode_png(bytes(blob))


def test_png_writer_rejects_bad_images(tmp_path):
    for bad in (np.zeros((4, 4, 5)), np.zeros((0, 3, 3)), np.zeros((2, 2, 3), dtype=np.int32)):
        with pytest.raises(SlimInputError):
            write_png(tmp_path / "x.png", bad)
    assert not list(tmp_path.iterdir())


def test_repeat_adds_ms_frames(model_path, tmp_path):
    """--repeat N draws N frames through the viewport's path: the first is
    drawn, the others come from the frame cache, and each has its time."""
    pytest.importorskip("bpy")
    stats = tmp_path / "s.json"
    assert run_cli(model_path, "-o", tmp_path / "r.png", "--backend", "gpu", "--size", 32, 24,
                   "--repeat", 3, "--stats", stats) == 0
    data = json.loads(stats.read_text())
    assert len(data["ms_frames"]) == 3 and data["cached_frames"] == 2


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_camera_clip_planes_cut_the_sphere_open(model_path, tmp_path, backend):
    """A camera JSON's clip_planes cut along each ray on both backends: the
    front cap above z = 0.3 is gone, the inside of the far wall shows."""
    if backend == "gpu":
        pytest.importorskip("bpy")
    camera = tmp_path / "cam.json"
    camera.write_text(json.dumps({"projection": "orthographic", "eye": [0, 0, 4], "target": [0, 0, 0],
                                  "ortho_height": 2.4, "near": 0.5, "far": 10,
                                  "clip_planes": [[0, 0, -1, 0.3]]}))
    npz = tmp_path / "cut.npz"
    assert run_cli(model_path, "-o", tmp_path / "cut.png", "--backend", backend, "--size", 48, 48,
                   "--camera", camera, "--buffers", npz) == 0
    with np.load(npz) as data:
        mask, position = data["mask"], data["position"]
    z = position[mask][:, 2]
    assert mask.sum() > 1000 and z.max() <= 0.3 + 1e-4
    assert (z < -0.5).sum() > 500  # the far wall, seen from inside
