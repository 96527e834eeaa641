"""A SLIM object behaves like a mesh in the real 3D view (issue 15), in the
Blender 4.3 and 5.2 GUIs under Xvfb (OpenGL): tests/blender_scripts/
slim_gui_object.py sets up the torus sample with render geometry and a
green cube under its ring in a top orthographic view; the screenshots are
judged here, from the pixels.

- A click on the ring selects the object, a click in the hole beside the
  origin does not; box select likewise; circle select (by origins in Object
  Mode, as for any mesh) at the origin selects it.
- The selected object gets Blender's outline, in the theme's active-object
  colour, hugging the silhouette; an unselected one gets none.
- Flat lighting with the Object, Material and Single colours: the exact
  preview's pixels equal Blender's own drawing of the mesh (the preview's
  handler off) within 3.5/255 on average; Studio lighting (Blender's studio
  light on the exact surface) within 5/255 on average of Blender's mesh; the
  preview drew each time.
- Silhouettes are antialiased: the preview leaves its outermost pixels to
  the render mesh, which Blender antialiases; at least half as many edge
  pixels of intermediate colour as Blender's mesh alone has.
- The preview's normal colours cover the pure green render mesh at every
  pixel inside the silhouette: the depth bias lets the exact surface win
  over its own mesh.
- MatCap, X-ray, Wireframe and Material Preview show Blender's drawing
  (the preview stands aside): MatCap changes the look, in X-ray the cube
  under the ring shows through, Wireframe draws wires, Material Preview
  shades the silhouette with EEVEE.
- Local view of the cube alone leaves the SLIM object out.
- The Attribute colour mode shows a coloured model's node colours: a torus
  red on its left and blue on its right.
- Alt+B: the clipping region cuts the right half away in the top view; the
  preview draws, cut exactly along its rays. Orbited, so the cut crosses
  the rays, the view's coverage equals the reference ray caster's with the
  same planes, with and without the preview.
"""

import json

import numpy as np
import pytest

from slim_addon.core.model.colours import linear_to_srgb
from slim_verify import blender_runner
from slim_verify.blender_runner import REPO, erode_mask, read_ppm

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_gui_object.py"
INTERIOR = 3  # pixels left out inside every silhouette (antialiasing, the origin's dot)


@pytest.fixture(scope="module", params=blender_runner.binary_lane_params())
def session(request, tmp_path_factory, extension_zip):
    version = request.param
    reason = blender_runner.chroot_missing_reason(version)
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("gui_object")
    run = blender_runner.run_blender_gui(SCRIPT, extension_zip, out_dir=out, binds=[extension_zip.parent],
                                         timeout=420, blender=version).check()
    assert blender_runner.tracebacks(run.stdout + run.stderr) == [], (run.stdout + run.stderr)[-3000:]
    report = run.json("report")
    x, y, w, h = report["region"]

    def image(name):
        return read_ppm(out / f"{name}.ppm")[y:y + h, x:x + w, :3].astype(np.float64)

    return report, image


def at(report, img, where):
    x, y = report[where]
    return img[report["region"][3] - 1 - y, x]


def silhouette(report, img):
    """The object's pixels: everything that is not the background colour (as
    seen through the torus' hole; the region's corners hold its header)."""
    background = at(report, img, "hole")
    h, w = img.shape[:2]
    (ox, oy), (rx, ry) = report["origin"], report["ring"]
    yy, xx = np.mgrid[h - 1:-1:-1, 0:w]  # region coordinates, from the bottom
    disc = (xx - ox) ** 2 + (yy - oy) ** 2 < (1.8 ** 2) * ((rx - ox) ** 2 + (ry - oy) ** 2)  # the torus' disc
    return disc & (np.abs(img - background).sum(axis=-1) > 30)


def srgb255(linear):
    """Display values (0..255) of linear colours: how Blender shows them."""
    return 255 * linear_to_srgb(linear)


def dilate_mask(mask, steps):
    return ~erode_mask(~mask, steps)


def test_blender_draws_the_render_mesh_without_a_bounds_box(session):
    report, _ = session
    assert report["display"] == ["TEXTURED", False] and report["faces"] > 1000


def test_clicks_and_box_select_go_through_the_surface(session):
    report, _ = session
    assert report["selects"] == {"click_ring": True, "click_hole": False, "box_ring": True, "box_hole": False,
                                 "circle_origin": True, "circle_ring": False}  # circles go by origins, as for meshes


def test_selected_object_gets_the_theme_outline_on_its_silhouette(session):
    report, image = session
    theme = np.array(report["theme_active"]) * 255
    selected, plain = image("flat_object"), image("flat_material")
    outline = np.abs(selected - theme).max(axis=-1) < 40
    shape = silhouette(report, image("flat_object_mesh"))
    edge = dilate_mask(shape, 3) & ~erode_mask(shape, 3)
    near = dilate_mask(shape, 8)  # not the view's text in the corner
    outline &= near
    assert outline.sum() > 800  # the torus' two rims, ~1,700 pixels around
    assert (outline & edge).sum() >= 0.95 * outline.sum()
    assert ((np.abs(plain - theme).max(axis=-1) < 40) & near).sum() < 20


@pytest.mark.parametrize("mode, color", [("flat_object", "object"), ("flat_material", "material"),
                                         ("flat_single", "single")])
def test_flat_colours_equal_blenders_own_drawing(session, mode, color):
    report, image = session
    preview, mesh = image(mode), image(mode + "_mesh")
    inside = erode_mask(silhouette(report, mesh), INTERIOR)
    if mode == "flat_object":
        inside &= ~dilate_mask(np.abs(preview - np.array(report["theme_active"]) * 255).max(-1) < 60, 2)
    diff = np.abs(preview - mesh).max(axis=-1)[inside]
    assert inside.sum() > 50_000
    # Measured on 4.3: 1 to 3 levels everywhere (mid-tones of the composited
    # colour come out up to 3/255 off Blender's own, the same on every pixel).
    assert diff.mean() <= 3.5 and np.percentile(diff, 99) <= 4.0
    assert np.abs(at(report, preview, "ring") - srgb255(report["colors"][color])).max() <= 4


def test_the_preview_drew_where_it_reproduces_blender_and_stood_aside_elsewhere(session):
    frames = session[0]["frames"]
    for mode in ("flat_object", "flat_material", "flat_single", "studio_material"):
        assert frames[mode] > frames.get(_before(frames, mode), 0), mode
    assert frames["matcap"] == frames["studio_material"] and frames["xray"] == frames["studio_material"]
    assert frames["flat_material_again"] > frames["xray"]


def _before(frames, mode):
    names = list(frames)
    return names[names.index(mode) - 1] if names.index(mode) else None


def test_studio_lighting_is_blenders(session):
    report, image = session
    preview, mesh = image("studio_material"), image("studio_material_mesh")
    inside = erode_mask(silhouette(report, mesh), INTERIOR)
    assert preview[inside].std(axis=0).max() > 10  # shaded, not flat
    # Blender's studio light on the exact surface against Blender's drawing of
    # the render mesh (its interpolated normals): measured on 4.3, mean 3.1
    # and 99th percentile 9 of 255.
    diff = np.abs(preview - mesh).max(axis=-1)[inside]
    assert diff.mean() <= 5.0 and np.percentile(diff, 99) <= 15.0


def intermediate_edge_pixels(report, img) -> int:
    """Pixels of the torus' disc between its colour and the background's
    (15 % to 85 % of the way on the channel that differs most)."""
    background, surface = at(report, img, "hole"), at(report, img, "ring")
    c = int(np.argmax(np.abs(surface - background)))
    t = (img[..., c] - background[c]) / (surface[c] - background[c])
    h, w = img.shape[:2]
    (ox, oy), (rx, ry) = report["origin"], report["ring"]
    yy, xx = np.mgrid[h - 1:-1:-1, 0:w]
    disc = (xx - ox) ** 2 + (yy - oy) ** 2 < (1.8 ** 2) * ((rx - ox) ** 2 + (ry - oy) ** 2)
    return int((disc & (t > 0.15) & (t < 0.85)).sum())


def test_silhouettes_are_antialiased_like_the_mesh(session):
    report, image = session
    preview, mesh = intermediate_edge_pixels(report, image("flat_material")), \
        intermediate_edge_pixels(report, image("flat_material_mesh"))
    # Measured: Blender's mesh alone about 2,060 such pixels; the preview
    # 1,373 on 4.3 and 1,454 on 5.2 (0.67 and 0.70 of that), and 230 (0.11)
    # when it drew its own outermost pixels, aliased.
    assert mesh > 1000 and preview >= 0.5 * mesh


def test_the_exact_surface_wins_over_its_own_mesh_everywhere(session):
    report, image = session
    shown = image("normal_over_green")
    # The mesh reaches up to its error (0.01 units, 1.5 px here) beyond the
    # exact silhouette, where the preview has no surface to draw over it.
    inside = erode_mask(silhouette(report, image("flat_material_mesh")), INTERIOR + 2)
    green = (shown[..., 1] > 200) & (shown[..., 2] < 60)
    assert inside.sum() > 50_000 and (green & inside).sum() == 0
    assert np.all(shown[inside][:, 2] > 150)  # the normal colours: blue >= 0.5 on surfaces facing the view


def test_matcap_changes_the_look(session):
    report, image = session
    inside = erode_mask(silhouette(report, image("studio_material")), INTERIOR)
    assert np.abs(image("matcap") - image("studio_material")).max(axis=-1)[inside].mean() > 10


def test_alt_b_clips_the_surface_outside_its_region(session):
    report, image = session
    clipped, solid = image("clipped"), image("flat_material_again")
    assert report["clipped"] and session[0]["frames"]["clipped"] > session[0]["frames"]["flat_material_again"]
    assert np.abs(at(report, clipped, "ring") - at(report, solid, "ring")).max() <= 3  # inside: drawn
    background = at(report, solid, "hole")
    assert np.abs(at(report, clipped, "cube") - background).max() <= 3  # outside: cut away, the cube too


_REFERENCES = {}  # the two shots of one lane's session share the reference


def reference_mask(report, shape):
    """The float64 reference ray caster's coverage of the orbited, clipped
    view: the same matrices, the same world planes in the torus' space,
    and the same view unclipped. Cast once per session (about 5 s)."""
    key = (json.dumps(report["oblique"], sort_keys=True), tuple(shape))
    if key not in _REFERENCES:
        _REFERENCES[key] = _cast_reference(report, shape)
    return _REFERENCES[key]


def _cast_reference(report, shape):
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.render import clip_region, raycast
    from slim_addon.core.render.camera import Camera
    from slim_addon.core.render.options import RenderOptions

    o = report["oblique"]
    view, proj = np.array(o["view_matrix"]), np.array(o["window_matrix"])
    assert proj[3, 3] == 1.0, "the recorded view should be orthographic"
    to_world = np.linalg.inv(view)
    target = np.array(o["view_location"])
    model_to_world = np.array(o["object_matrix"])
    assert np.allclose(model_to_world, np.eye(4)), "the reference below assumes the torus at the origin"
    planes = clip_region.transformed(np.array(o["clip_planes"])[np.linalg.norm(np.array(o["clip_planes"])[:, :3],
                                                                             axis=1) > 0], model_to_world)
    h, w = shape
    cam = Camera("orthographic", eye=tuple(target + 20.0 * to_world[:3, 2]), target=tuple(target),
                 up=tuple(to_world[:3, 1]), ortho_height=2.0 / proj[1, 1], near=1.0, far=40.0, width=w, height=h,
                 clip_planes=planes)
    options = RenderOptions(backface_culling=bool(o["backface_culling"]))
    model = load_model(str(REPO / "sample_models" / "torus.slim"))
    whole = raycast.render(model, Camera(**{**cam.__dict__, "clip_planes": None}), options)["mask"]
    return raycast.render(model, cam, options)["mask"], whole


@pytest.mark.parametrize("shot", ["clipped_oblique", "clipped_oblique_mesh"])
def test_alt_b_cuts_where_the_reference_with_the_same_planes_cuts(session, shot):
    """Orbited after Alt+B, the cut crosses the rays. The view's coverage
    (preview over the mesh, and Blender's own clipped mesh) equals the
    reference ray caster's with the recorded planes, but for a ring of
    2 px along every edge (antialiasing, the mesh's error)."""
    report, image = session
    if shot == "clipped_oblique":  # the preview drew this one (the other is Blender's mesh alone)
        assert report["frames"]["clipped_oblique"] > report["frames"]["clipped"]
    img = image(shot)
    background = at(report, image("flat_material_again"), "hole")
    shown = np.abs(img - background).sum(axis=-1) > 30
    ref, whole = reference_mask(report, shown.shape)
    assert (ref != whole).sum() > 0.1 * whole.sum(), "the planes should cut a real part of the torus away"
    edge = dilate_mask(ref, 2) & ~erode_mask(ref, 2)
    near = dilate_mask(ref, 12)  # the view's overlays (gizmo, text) lie elsewhere
    wrong = (shown != ref) & near & ~edge
    assert wrong.sum() <= 0.002 * ref.sum(), (shot, int(wrong.sum()), int(ref.sum()))


def test_local_view_of_another_object_leaves_it_out(session):
    """Numpad / on the cube alone: the torus is neither drawn by the preview
    (its frame count stays) nor by Blender; the cube under its ring shows."""
    report, image = session
    assert report["local_view"] and not report["local_view_after"]
    assert report["frames"]["local_cube"] == report["frames"]["flat_material_again"]
    local, solid = image("local_cube"), image("flat_material_again")
    background = at(report, solid, "hole")
    assert np.abs(at(report, local, "ring") - background).max() <= 3
    assert np.abs(at(report, local, "cube") - at(report, solid, "cube")).max() > 30  # the cube, no longer hidden


def test_wireframe_and_material_preview_are_blenders_drawing_of_the_mesh(session):
    """Wireframe: the mesh's wires over the background inside the torus'
    silhouette; Material Preview: EEVEE shades the whole silhouette, unlike
    the flat colour; the preview drew neither (its frame count stays)."""
    report, image = session
    frames = report["frames"]
    assert frames["wireframe"] == frames["material_preview"] == frames["normal_over_green"]
    flat = image("flat_material_again")
    inside = erode_mask(silhouette(report, flat), INTERIOR)
    background = at(report, flat, "hole")
    wires = np.abs(image("wireframe") - background).sum(axis=-1) > 30
    assert 0.02 < wires[inside].mean() < 0.6, wires[inside].mean()
    lit = image("material_preview")
    assert (np.abs(lit - background).sum(axis=-1) > 30)[inside].mean() > 0.97
    assert np.abs(lit - flat).max(axis=-1)[inside].mean() > 5


def test_attribute_colour_mode_shows_the_node_colours(session):
    """The torus red on its left (x < 0) and blue on its right: Blender's
    Attribute mode shows them through the render mesh's colour attribute,
    in display colours, with the preview standing aside."""
    report, image = session
    img = image("attribute")
    assert report["attribute_frames"] == 0
    assert "slim_color" in report["attribute_layers"]
    colors = report["colors"]
    for where, name in (("ring", "attribute_left"), ("ring_right", "attribute_right")):
        shown = at(report, img, where)
        assert np.abs(shown - srgb255(np.array(colors[name]))).max() <= 6, (where, shown)


def test_xray_shows_the_cube_behind_the_ring(session):
    report, image = session
    xray, solid = image("xray"), image("flat_material_again")
    over_cube, beside = at(report, xray, "cube"), at(report, xray, "ring")
    assert np.abs(at(report, solid, "cube") - at(report, solid, "ring")).max() <= 3  # solid: the cube is hidden
    assert over_cube[1] - beside[1] > 20  # X-ray: the green cube shows through the ring
