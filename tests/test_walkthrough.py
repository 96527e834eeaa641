"""The README walkthrough (docs/WALKTHROUGH.md) in the real UI: Blender 4.3
under Xvfb installs the built extension, imports the torus, fits the blob
scan, switches shading, zooms out with level of detail and converts to a
mesh, one screenshot per step; `blender -b` then renders the saved file
with slim.render_preview. tools/make_screenshots.py runs the same code to
regenerate docs/images/walkthrough_*.png. Checks the screenshots' pixels
against the SLIM renderer's own mask, and what each step made. On 4.3
only: the 5.2 binary's GUI lanes (tests/test_blender_gui.py) cover the
draw handler and compositing there at a fraction of this session's cost
(docs/DEVELOPING.md, "Blender versions")."""

import importlib.util
import re

import numpy as np
import pytest

from slim_addon.core.model.colours import linear_to_srgb
from slim_verify.blender_runner import REPO, erode_mask, read_ppm

BACKGROUND_LUMINANCE = 61  # Blender's default theme, 3D view background grey
PUBLISHED = REPO / "docs" / "images"
WALKTHROUGH = REPO / "docs" / "WALKTHROUGH.md"
MAX_BYTES = 300_000  # per UI screenshot
PALETTE_LIMIT = 256  # a lossless render has more distinct colours than any palette


def load_tool():
    spec = importlib.util.spec_from_file_location("make_screenshots", REPO / "tools" / "make_screenshots.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory, extension_zip):
    from slim_verify import blender_runner

    reason = blender_runner.chroot_missing_reason()
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("walkthrough")
    report = load_tool().capture(extension_zip, out)
    return report, out


def view_pixels(out, name, shot):
    """The 3D view region of screenshot `name`, int RGB, and its SLIM mask."""
    x, top, w, h = shot["view_region"]
    pixels = read_ppm(out / f"{name}.ppm").astype(int)[top:top + h, x:x + w]
    with np.load(out / f"{name}.npz") as data:
        return pixels, data["mask"]


def drawn_as_rendered(out, name, pixels, mask) -> np.ndarray:
    """Per pixel inside the mask (2 px in from its edge, which the render
    mesh's antialiased edge takes): whether the screen shows the renderer's
    own colour (linear, through Blender's sRGB view) within 10 of 255 (the
    composite's path to the screen rounds dark and mid tones by up to 9)."""
    with np.load(out / f"{name}.npz") as data:
        expected = 255 * linear_to_srgb(data["color"])
    inner = erode_mask(mask, 2)
    return (np.abs(pixels - expected).max(axis=2) <= 10)[inner]


def test_runs_clean(walkthrough):
    report, _ = walkthrough
    assert report["blender"].startswith("4.3")
    output = report["gui_output"] + report["render_output"]
    assert "Traceback" not in output, output[-3000:]
    assert "SLIM:" not in output.replace("SLIM: applied the carrier's transform", ""), output[-3000:]


def test_every_screenshot_has_content(walkthrough):
    report, out = walkthrough
    tool = load_tool()
    assert set(report["shots"]) == {f"walkthrough_{name}" for name in tool.SHOTS} | {tool.VIEWPORT_SHOT}
    for name in report["shots"]:
        pixels = read_ppm(out / f"{name}.ppm")
        assert pixels.shape == (800, 1280, 3)
        assert pixels.std() > 15, f"{name} looks blank"
        assert len(np.unique(pixels.reshape(-1, 3) @ np.array([65536, 256, 1]))) > 1000, name


def test_install_shows_the_extension_in_preferences(walkthrough):
    report, _ = walkthrough
    assert report["install"] == ["FINISHED"] and report["enabled"]
    assert report["windows_with_preferences"] == 2
    assert report["shots"]["walkthrough_install"]["installed"] == ["bl_ext.user_default.slim_surfaces"]


@pytest.mark.parametrize("name,shading", [("walkthrough_import", "studio"), ("walkthrough_fit", "studio"),
                                          ("walkthrough_shading", "normal"), ("walkthrough_lod", "studio"),
                                          ("walkthrough_mesh", "studio")])
def test_surface_is_on_screen_where_the_renderer_drew_it(walkthrough, name, shading):
    report, out = walkthrough
    shot = report["shots"][name]
    assert shot["slim"]["stats"]["error"] == "" and shot["slim"]["stats"]["drawn_nodes"] > 0
    pixels, mask = view_pixels(out, name, shot)
    assert shot["slim"]["mask_pixels"] == mask.sum() > 5000
    luminance = pixels.mean(axis=2)
    chroma = pixels.max(axis=2) - pixels.min(axis=2)
    lit_grey = (luminance > BACKGROUND_LUMINANCE + 30) & (chroma < 20)
    inner = erode_mask(mask, 2)  # antialiased silhouettes left out
    if shading == "normal":
        assert (chroma[inner] > 50).mean() > 0.97, "normals as colours"
    if name != "walkthrough_lod":  # there the support spheres are drawn over it in blue
        # The renderer's colours on screen (the bounds box and the origin's
        # overlays cross some pixels).
        assert drawn_as_rendered(out, name, pixels, mask).mean() > 0.97
    # Around the surface (its box plus a margin), nothing else looks like it.
    rows, cols = np.nonzero(mask)
    box = np.zeros_like(mask)
    box[max(rows.min() - 8, 0):rows.max() + 8, max(cols.min() - 8, 0):cols.max() + 8] = True
    ring = box & erode_mask(~mask, 3)
    assert ring.sum() > 3000 and lit_grey[ring].mean() < 0.02
    # The mask's box holds the object's projected centre.
    x, top = shot["view_region"][:2]
    cx, cy = shot["slim"]["screen_center"]
    assert cols.min() < cx - x < cols.max() and rows.min() < cy - top < rows.max()


def test_fit_asks_for_its_options_first(walkthrough):
    report, out = walkthrough
    shot = report["shots"]["walkthrough_fit_dialog"]
    assert shot["dialog"] == ["RUNNING_MODAL"]  # the dialog is up ...
    assert "OBJECT_OT_slim_fit" not in shot["modal"] and "blob_scan_slim" not in shot["objects"]  # ... nothing runs
    # It opens under the pointer, in the middle of the 3D view: the theme's dark popup grey
    # (24, 24, 24) there, which no other shot has.
    def popup_grey(name):
        x, top, w, h = report["shots"][name]["view_region"]
        cx, cy = x + w // 2, top + h // 2
        block = read_ppm(out / f"{name}.ppm").astype(int)[cy - 40:cy + 41, cx - 40:cx + 41]
        return (np.abs(block - 24).max(axis=2) <= 3).mean()

    assert popup_grey("walkthrough_fit_dialog") > 0.5
    assert popup_grey("walkthrough_fit") < 0.05  # the OK closed it, and the fit ran


def test_fit_and_sidebar(walkthrough):
    report, _ = walkthrough
    assert report["fit_started"] == ["RUNNING_MODAL"] and "OBJECT_OT_slim_fit" in report["fit_modal"]
    shot = report["shots"]["walkthrough_fit"]
    assert shot["scan"]["vertices"] == 30000
    assert shot["fitted_nodes"] > 50 and shot["slim"]["stats"]["nodes"] == shot["fitted_nodes"]
    # The add-on preference prefills the dialog; its OK (Return) ran the fit.
    assert shot["fit"]["tolerance_option"] == pytest.approx(3e-3) and shot["fit"]["relative"]
    assert shot["fit"]["input_points"] == 30000
    # Close up, with the default threshold, every leaf is drawn.
    assert shot["slim"]["stats"]["drawn_nodes"] == shot["fitted_leaves"] < shot["fitted_nodes"]
    assert shot["sidebar_category"] == "SLIM" and shot["sidebar"][2] > 150
    assert report["shots"]["walkthrough_shading"]["shading"] == "normal"


def test_lod_draws_fewer_nodes_from_far_away(walkthrough):
    report, _ = walkthrough
    near = report["shots"]["walkthrough_fit"]["slim"]["stats"]["drawn_nodes"]
    far = report["shots"]["walkthrough_lod"]["slim"]["stats"]["drawn_nodes"]
    # Fewer, not far fewer: the cut's shading bound keeps most of this fit's
    # inner nodes out (their normals turn from their leaves'); what the bound
    # keeps and costs is tests/test_lod.py's and the LOD bench's.
    assert 0 < far < near


def test_convert_to_mesh_makes_a_mesh_the_size_of_the_scan(walkthrough):
    report, out = walkthrough
    assert report["convert_started"] == ["RUNNING_MODAL"]
    shot = report["shots"]["walkthrough_mesh"]
    mesh = shot["mesh"]
    assert mesh["faces"] > 10000 and mesh["vertices"] > 5000 and shot["shading_type"] == "SOLID"
    scan = report["shots"]["walkthrough_fit"]["scan"]["dimensions"]
    assert mesh["dimensions"] == pytest.approx(scan, rel=0.03)
    # Drawn by Blender as a solid mesh, right of the SLIM object.
    pixels = read_ppm(out / "walkthrough_mesh.ppm").astype(int)
    cx, cy = mesh["screen_center"]
    patch = pixels[cy - 20:cy + 21, cx - 20:cx + 21].mean(axis=2)
    assert patch.mean() > BACKGROUND_LUMINANCE + 30
    assert cx > shot["slim"]["screen_center"][0] + 60


def test_background_render(walkthrough):
    from PIL import Image

    report, out = walkthrough
    render = report["render"]
    assert render["install"] == ["FINISHED"] and render["result"] == ["FINISHED"]
    assert render["slim_objects"] == ["blob_scan_slim"]
    assert re.match(r"Info: SLIM preview: 1 object\(s\), [1-9]\d* nodes drawn", render["message"]), render["message"]
    with Image.open(out / "walkthrough_render.png") as image:
        assert image.size == tuple(render["size"]) == (1200, 800)
        pixels = np.asarray(image.convert("RGB")).astype(int)
    luminance = pixels.mean(axis=2)
    surface = luminance > 60  # over the world colour, about 13 of 255
    assert 0.05 < surface.mean() < 0.8
    assert np.percentile(luminance[surface], 95) - np.percentile(luminance[surface], 5) > 40, "shaded"


def test_publish_keeps_renders_lossless_and_screenshots_small(walkthrough, tmp_path):
    """UI screenshots become palette PNGs; the render and the viewport
    picture keep every colour (a palette bands their smooth shading)."""
    from PIL import Image

    report, out = walkthrough
    tool = load_tool()
    written = tool.publish(out, tmp_path, tmp_path / "blender_viewport.png")
    assert {path.name for path in written} == ({f"walkthrough_{name}.png" for name in tool.SHOTS}
                                                | {tool.RENDER, "blender_viewport.png"})
    for path in written:
        with Image.open(path) as image:
            lossless = path.name in (tool.RENDER, "blender_viewport.png")
            assert (image.mode != "P") == lossless, (path.name, image.mode)
            assert 400 <= image.width <= 1400, path.name
            if not lossless:
                assert path.stat().st_size < MAX_BYTES, path.name
                continue
            pixels = np.asarray(image.convert("RGB"))
            assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > PALETTE_LIMIT, path.name
    with Image.open(tmp_path / "blender_viewport.png") as image:
        x, top, width, height = report["shots"]["walkthrough_viewport"]["view_region"]
        assert image.size == (min(width, tool.MAX_WIDTH), image.height)


def test_viewport_picture_shows_the_surface_and_the_cube(walkthrough):
    report, out = walkthrough
    shot = report["shots"]["walkthrough_viewport"]
    assert shot["slim"]["stats"]["error"] == "" and shot["slim"]["stats"]["drawn_nodes"] > 0
    assert report["viewport_render_mesh"] and shot["display_type"] == "TEXTURED"  # the keeper's render mesh
    pixels, mask = view_pixels(out, "walkthrough_viewport", shot)
    assert mask.sum() > 20000
    luminance = pixels.mean(axis=2)
    lit = luminance > BACKGROUND_LUMINANCE + 30
    # The renderer's colours on screen, or the cube where it is in front.
    shown = drawn_as_rendered(out, "walkthrough_viewport", pixels, mask) | lit[erode_mask(mask, 2)]
    assert shown.mean() > 0.97, "the surface is drawn where the renderer says, in its colours"
    # Lit pixels the SLIM surface does not cover: the cube's part in front of or beside it.
    assert (lit & erode_mask(~mask, 3)).sum() > 2000, "no cube beside the surface"


def test_published_images_match_the_walkthrough_page():
    """docs/WALKTHROUGH.md shows every published image, each small enough."""
    text = WALKTHROUGH.read_text(encoding="utf-8")
    linked = set(re.findall(r"\(images/(walkthrough_\w+\.png)\)", text))
    published = {path.name for path in PUBLISHED.glob("walkthrough_*.png")}
    tool = load_tool()
    expected = {f"walkthrough_{name}.png" for name in tool.SHOTS} | {tool.RENDER}
    assert linked == published == expected
    for name in published - {tool.RENDER}:
        assert (PUBLISHED / name).stat().st_size < MAX_BYTES, name
    assert tool.VIEWPORT.is_file()
