"""The benchmark report's summaries and the generated blocks of the docs:
the sentences quote the defaults and the worst cases (never the best row),
and a page's generated block is rewritten whole or not at all."""

import json

import pytest

from bench import report
from slim_addon.core.lod.cut import DEFAULT_ERROR_PIXELS
from slim_verify.docblock import begin_marker, read_block, replace_block, END

README = report.REPO / "README.md"


def _lod_row(threshold, view="framed", normals_off=0.001, ms_lod=10.0, ms_all=20.0, depth=0.2, bound=1.5):
    return {"model": "m", "view": view, "threshold": threshold, "bound": bound, "coverage": 0.01, "drawn": 100,
            "leaves": 1000, "ms_lod": ms_lod, "ms_all": ms_all, "depth_px_p99": depth, "depth_px_max": 3 * depth,
            "surface_px_p99": depth / 2, "surface_px_max": depth, "surface_px_max_facing": depth / 3,
            "surface_over": 2, "surface_over_facing": 0, "common_pixels": 5000, "silhouette_px": 0.0,
            "predicted": ms_all / ms_lod, "normals_off": normals_off, "iou": 0.999}


def test_lod_summary_quotes_the_defaults_the_small_view_and_the_worst_frame():
    from bench import section_lod

    rows = [_lod_row(0.03, depth=0.01), _lod_row(DEFAULT_ERROR_PIXELS, normals_off=0.02),
            _lod_row(10.0, normals_off=0.5, ms_lod=30.0, depth=4.0),
            _lod_row(10.0, normals_off=0.9, ms_lod=1.0, bound=None),  # faster, but not bounded
            _lod_row(DEFAULT_ERROR_PIXELS, view="small", normals_off=0.005, ms_lod=16.0),
            _lod_row(1.0, view="small", normals_off=0.6, ms_lod=8.0, bound=None)]
    text = section_lod.summary(rows)
    assert f"defaults ({DEFAULT_ERROR_PIXELS:g} px, shading bound on)" in text
    assert "2.0% of normals off" in text  # the default row's, not the best row's 0.1%
    assert ("m covering 1.0% of the image:* the fastest cut with at most 1% of normals off by more than 2 "
            f"degrees is {DEFAULT_ERROR_PIXELS:g} px with the bound at 1.25x; the fastest of the sweep is 1 px "
            "without the bound at 2.50x with 60.0% of normals off.") in text
    assert "Worst normals with the bound: m, framed, 10 px with the bound: 50.0%" in text
    assert "Least gain: m, framed, 10 px with the bound: 30 ms with LOD against 20 ms" in text
    assert "the cost model's figure for it 0.67x, its least over all frames 0.67x" in text


def _plane_buffers(camera, offset: float, tilt_deg: float, empty_columns: int = 0):
    """A plane through the camera's target, tilted about the x axis, moved
    `offset` along its normal; the first `empty_columns` columns empty."""
    import math

    import numpy as np

    h, w = camera.height, camera.width
    t = math.radians(tilt_deg)
    normal = np.array([0.0, math.sin(t), math.cos(t)])
    origin = np.asarray(camera.target, dtype=float) + offset * normal
    eye = np.asarray(camera.eye, dtype=float)
    ys, xs = np.mgrid[0:h, 0:w]
    fwd = (np.asarray(camera.target) - eye) / np.linalg.norm(np.asarray(camera.target) - eye)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    half = math.tan(math.radians(camera.fov_y_deg) / 2)
    u = (2 * (xs + 0.5) / w - 1) * half * w / h
    v = (1 - 2 * (ys + 0.5) / h) * half
    dirs = fwd + u[..., None] * right + v[..., None] * up  # dirs . fwd = 1: the ray parameter is the depth
    depth = ((origin - eye) @ normal) / (dirs @ normal)
    position = eye + depth[..., None] * dirs
    mask = np.ones((h, w), dtype=bool)
    mask[:, :empty_columns] = False
    return {"mask": mask, "depth": np.where(mask, depth, np.inf).astype(np.float32),
            "position": position.astype(np.float32), "normal": np.broadcast_to(normal, (h, w, 3)).astype(np.float32)}


def test_lod_error_measures_surface_distance_not_depth_along_a_grazing_ray():
    """Two parallel planes a known distance apart, seen at 80 degrees: the
    surface distance is that distance in pixels, the depth difference along
    the ray 1/cos times it; a silhouette moved by 3 pixels shows as such."""
    import math

    from bench.section_lod import lod_error
    from slim_addon.core.render.camera import Camera

    import numpy as np

    cam = Camera("perspective", eye=(0.0, 0.0, 10.0), target=(0.0, 0.0, 0.0), fov_y_deg=30, width=64, height=48)
    per_depth = 2 * math.tan(math.radians(15)) / 48  # model units per pixel at depth 1
    gap = 0.25 * 10.0 * per_depth  # a quarter of a pixel at the target
    full = _plane_buffers(cam, 0.0, 80.0)
    lod = _plane_buffers(cam, gap, 80.0)
    expected = gap / (full["depth"].astype(float) * per_depth)  # the gap in each pixel's footprint
    err = lod_error(full, lod, cam, threshold=0.3)
    assert err["surface_px_p99"] == pytest.approx(np.percentile(expected, 99), rel=1e-3)
    assert err["surface_px_max"] == pytest.approx(expected.max(), rel=1e-3)
    assert 0 < err["surface_over"] == int(np.count_nonzero(expected > 0.3)) < expected.size
    assert err["depth_px_p99"] > 2 * err["surface_px_p99"]  # along the ray: 1 / cos times, cos <= 0.45 here
    ray = full["position"] - np.asarray(cam.eye)
    cos = np.abs(ray @ full["normal"][0, 0]) / np.linalg.norm(ray, axis=-1)
    facing = cos >= 0.3
    assert 0 < facing.sum() < facing.size
    assert err["surface_over_facing"] == int(np.count_nonzero(facing & (expected > 0.3)))
    assert err["surface_px_max_facing"] == pytest.approx(expected[facing].max(), rel=1e-3)
    assert err["silhouette_px"] == 0.0 and err["iou"] == 1.0
    edge_at_10 = _plane_buffers(cam, 0.0, 80.0, empty_columns=10)
    for moved in (1, 3):
        err = lod_error(edge_at_10, _plane_buffers(cam, 0.0, 80.0, empty_columns=10 + moved), cam, threshold=1.0)
        assert err["silhouette_px"] == moved - 0.5  # the farthest wrong pixel's centre from the edge at x = 10
        assert err["surface_px_max"] < 1e-3


def _render_row(model, size, depth_max, normal_max):
    return {"model": model, "size": size, "iou": 1.0, "depth_p995": depth_max / 10, "depth_max": depth_max,
            "weight_p995": 1e-5, "weight_max": normal_max / 20,
            "normal_p99": normal_max / 10, "normal_max": normal_max, "nan": 0, "cpu_reference_ms": 100.0,
            "gpu_ms": 10.0, "raster_ms": 5.0}


def test_render_summary_names_the_worst_frame_of_each_maximum():
    rows = [_render_row("a", 512, 1e-6, 0.5), _render_row("bunny fit", 1024, 4e-3, 11.8),
            _render_row("c", 256, 2e-6, 0.1)]
    text = report.render_summary(rows, report.Plan())
    assert "max 4.0e-03 (bunny fit, 1024²) of the diagonal" in text
    assert "max 11.800 (bunny fit, 1024²) degrees" in text
    assert "weight sum p99.5 <= 1.0e-05" in text and "max 5.9e-01 (bunny fit, 1024²)" in text


def test_replace_block_rewrites_only_the_inside(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"intro\n{begin_marker('x')}\nold\n{END}\noutro\n")
    replace_block(page, "x", "new figures")
    assert page.read_text() == f"intro\n{begin_marker('x')}\nnew figures\n{END}\noutro\n"
    assert read_block(page, "x") == "new figures"
    assert not list(tmp_path.glob(".*partial"))


@pytest.mark.parametrize("text", ["no markers at all\n", f"{begin_marker('x')}\nno end\n",
                                  f"{begin_marker('x')}\n{END}\n{begin_marker('x')}\n{END}\n"])
def test_replace_block_refuses_a_page_without_exactly_one_block(tmp_path, text):
    page = tmp_path / "page.md"
    page.write_text(text)
    with pytest.raises(ValueError):
        replace_block(page, "x", "figures")
    assert page.read_text() == text  # nothing half-written


def test_readme_benchmark_figures_come_from_make_bench():
    """The README's figures are the generated block, written by a full run
    (it names its run), and the hand-written text around it has none."""
    block = read_block(README, report.README_BLOCK)
    assert block.startswith("From the `make bench` run of "), block[:200]
    for section in ("**Fitting**", "**GPU passes**", "**Polygonization**"):
        assert section in block
    assert "(default)" in block
    lod = read_block(README, report.section_block("lod"))
    assert lod.startswith("*From the `make bench` run of section `lod`, "), lod[:200]
    assert "**Level of detail**" in lod and "At the defaults" in lod


def test_readme_gets_a_block_per_further_section(tmp_path):
    """A section outside the core ones writes its README lines into a block
    of its own after README_BLOCK, created on its first run and rewritten by
    the next; a core section's lines wait for a full run."""
    from bench.report import Page, write_readme

    readme = tmp_path / "README.md"
    readme.write_text("# R\n\n" + begin_marker(report.README_BLOCK) + "\nold\n" + END + "\n\nhand text\n")
    for figure in ("1 ms", "2 ms"):
        page = Page(tmp_path / "b.md")
        for name, text in (("fit", f"fit {figure}"), ("lod", f"lod {figure}")):
            with page.section(name):
                page.readme += [text]
        write_readme(readme, page, whole=False)
    text = readme.read_text()
    assert "old" in text and "fit 2 ms" not in text  # the core block waits for a full run
    assert read_block(readme, report.section_block("lod")).endswith("lod 2 ms") and "lod 1 ms" not in text
    assert text.index("old") < text.index("lod 2 ms") < text.index("hand text")
    write_readme(readme, page, whole=True)
    assert "fit 2 ms" in read_block(readme, report.README_BLOCK) and "lod 2 ms" not in read_block(
        readme, report.README_BLOCK)


def test_a_run_of_some_sections_rewrites_only_their_blocks(tmp_path):
    """`make bench SECTIONS=...`: the page keeps the other sections' blocks
    and gains a block for a section new to it; results.json merges."""
    from bench.report import Page

    path = tmp_path / "benchmarks.md"
    full = Page(path)
    full.add("# Benchmarks", "")
    for name, figure in (("fit", "11 s"), ("lod", "22 ms")):
        with full.section(name):
            full.add(f"{name}: {figure}")
        full.results[name] = figure
    full.write(whole=True)
    part = Page(path)
    part.add("# Benchmarks (a partial run's header, not written)", "")
    for name, figure in (("lod", "33 ms"), ("frames", "44 ms")):
        with part.section(name):
            part.add(f"{name}: {figure}")
        part.results[name] = figure
    part.write(whole=False)
    text = path.read_text()
    assert "fit: 11 s" in text and "lod: 33 ms" in text and "frames: 44 ms" in text
    assert "22 ms" not in text and "partial run" not in text
    assert text.index("fit: 11 s") < text.index("lod: 33 ms") < text.index("frames: 44 ms")
    assert json.loads((tmp_path / "benchmarks" / "results.json").read_text()) == {
        "fit": "11 s", "lod": "33 ms", "frames": "44 ms"}
