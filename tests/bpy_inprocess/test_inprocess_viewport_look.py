"""How a SLIM object shows in a 3D view (slim_addon/blender/viewport_look.py)
in process, bpy 5.0.1: Blender draws its render mesh ('TEXTURED'), the exact
preview is composited over it only where it reproduces Blender's Solid look
('BOUNDS' while the mesh has no render rows: Blender dots vertex-only meshes),
with a depth bias of DEPTH_BIAS_ERRORS times the render mesh's error; old files' 'BOUNDS'
objects are migrated once on load and a user's later choice is kept. The
pixels are judged in the real GUI (tests/test_blender_gui_object.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import import_sample  # noqa: E402
from slim_addon.blender import datablock, render_geometry, viewport_look  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

SAMPLE = REPO / "sample_models" / "sphere.slim"


def space(kind='SOLID', light='STUDIO', color_type='MATERIAL', xray=False):
    return SimpleNamespace(shading=SimpleNamespace(type=kind, light=light, color_type=color_type, show_xray=xray,
                                                   single_color=(0.1, 0.2, 0.3)))


@pytest.fixture
def sphere(empty_file):
    obj = import_sample(str(SAMPLE))
    assert obj.display_type == 'BOUNDS' and not obj.show_bounds  # vertex-only: Blender would dot every node
    return obj


def test_without_render_rows_the_preview_always_shows(sphere):
    assert datablock.render_vertex_count(sphere.data) == 0
    for view in (space('WIREFRAME'), space('MATERIAL'), space(xray=True), space(light='MATCAP')):
        assert viewport_look.preview_shows(sphere, view)
    assert viewport_look.depth_bias(sphere, space()) == 0.0


def test_with_render_rows_blender_draws_what_the_preview_cannot(sphere):
    render_geometry.update([sphere], force=True)
    assert datablock.render_vertex_count(sphere.data) > 0 and len(sphere.data.polygons) > 0
    assert sphere.display_type == 'TEXTURED'  # the add-on's display follows the render rows
    bpy.context.scene.render.engine = 'BLENDER_WORKBENCH'  # Rendered: the preview over Workbench's drawing
    shows = {name: viewport_look.preview_shows(sphere, view) for name, view in {
        "studio": space(), "flat": space(light='FLAT'), "object": space(color_type='OBJECT'),
        "single": space(color_type='SINGLE'), "rendered": space('RENDERED'), "offscreen": None,
        "wireframe": space('WIREFRAME'), "material_preview": space('MATERIAL'), "xray": space(xray=True),
        "matcap": space(light='MATCAP'), "attribute": space(color_type='VERTEX'),
        "random": space(color_type='RANDOM'), "texture": space(color_type='TEXTURE')}.items()}
    assert [k for k, v in shows.items() if v] == ["studio", "flat", "object", "single", "rendered", "offscreen"]
    bpy.context.scene.render.engine = 'CYCLES'  # Cycles draws the current render mesh itself
    assert not viewport_look.preview_shows(sphere, space('RENDERED'))
    error = float(sphere.data[datablock.PROP_RENDER_ERROR])
    assert error > 0 and viewport_look.depth_bias(sphere, space()) == pytest.approx(viewport_look.DEPTH_BIAS_ERRORS * error)
    assert viewport_look.depth_bias(sphere, None) == 0.0
    sphere.display_type = 'BOUNDS'  # the user's choice: Blender draws no faces, the preview everywhere
    assert viewport_look.preview_shows(sphere, space('WIREFRAME')) and viewport_look.depth_bias(sphere, space()) == 0
    render_geometry.update([sphere], force=True)
    assert sphere.display_type == 'BOUNDS'  # and the add-on leaves it alone


def test_the_display_follows_the_render_rows_both_ways(sphere):
    render_geometry.update([sphere], force=True)
    assert sphere.display_type == 'TEXTURED'
    datablock.write_model_to_mesh(sphere.data, datablock.model_from_object(sphere))  # new data: rows dropped
    assert datablock.render_vertex_count(sphere.data) == 0 and sphere.display_type == 'BOUNDS'


def real_space(light='STUDIO', color_type='MATERIAL'):
    """A View3DShading of Blender's own (the scene's display shading, which
    background mode has): its studio light and specular settings."""
    shading = bpy.context.scene.display.shading
    shading.light, shading.color_type, shading.single_color = light, color_type, (0.1, 0.2, 0.3)
    return SimpleNamespace(shading=shading)


def test_the_preview_takes_the_views_colour_and_lighting(sphere):
    material = bpy.data.materials.new("blue")
    material.diffuse_color = (0.2, 0.4, 0.9, 1.0)
    material.roughness, material.metallic = 0.25, 0.5
    sphere.color = (0.8, 0.2, 0.1, 1.0)
    options = viewport_look.view_options(sphere, real_space())
    assert options.base_color == pytest.approx(viewport_look.NO_MATERIAL_COLOR)
    assert options.shading == "solid" and options.solid.roughness == pytest.approx(0.4)  # Blender's default
    sphere.data.materials.append(material)
    options = viewport_look.view_options(sphere, real_space(light='FLAT'))
    assert options.shading == "flat" and options.base_color == pytest.approx((0.2, 0.4, 0.9))
    options = viewport_look.view_options(sphere, real_space())
    assert (options.solid.roughness, options.solid.metallic) == pytest.approx((0.25, 0.5))
    studio = bpy.context.scene.display.shading.selected_studio_light
    assert options.solid.directions[1] == pytest.approx(studio.solid_lights[1].direction)
    assert options.solid.use_specular  # the Default light has a specular pass
    bpy.context.scene.display.shading.show_specular_highlight = False
    assert not viewport_look.view_options(sphere, real_space()).solid.use_specular
    options = viewport_look.view_options(sphere, real_space(color_type='OBJECT'))
    assert options.base_color == pytest.approx((0.8, 0.2, 0.1)) and options.solid.roughness == pytest.approx(0.4)
    options = viewport_look.view_options(sphere, real_space(color_type='SINGLE'))
    assert options.shading == "solid" and options.base_color == pytest.approx((0.1, 0.2, 0.3))
    sphere.slim.shading = 'normal'
    assert viewport_look.view_options(sphere, real_space()).shading == "normal"
    assert viewport_look.preview_shows(sphere, space(light='MATCAP'))  # the add-on's normal view stays on


def test_clipping_draws_the_preview_cut_and_opens_back_faces(sphere):
    """Alt+B: the preview draws (cut exactly along its rays); Blender's six
    clip rows hold four planes and two zero rows, which are no plane; a cut
    surface shows its back faces unless the view culls them."""
    render_geometry.update([sphere], force=True)
    assert viewport_look.preview_shows(sphere, space())
    rows = [(1.0, 0.0, 0.0, 0.5), (0.0, -2.0, 0.0, 1.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, -1.0, 2.0)]
    rv3d = SimpleNamespace(use_clip_planes=True, clip_planes=rows + [(0.0,) * 4] * 2)
    assert viewport_look.view_clip_planes(rv3d) == pytest.approx(np.array(rows))
    assert viewport_look.view_clip_planes(SimpleNamespace(use_clip_planes=False, clip_planes=rows)) is None
    assert viewport_look.view_clip_planes(None) is None
    shading = bpy.context.scene.display.shading
    shading.show_backface_culling = False
    assert viewport_look.view_options(sphere, real_space(), clipped=True).culling_for(True) is False
    assert viewport_look.view_options(sphere, real_space(), clipped=False).culling_for(True) is True
    shading.show_backface_culling = True
    assert viewport_look.view_options(sphere, real_space(light='FLAT'), clipped=True).culling_for(True) is True


def test_old_files_bounds_display_is_migrated_once_on_load(sphere, tmp_path):
    render_geometry.update([sphere], force=True)
    sphere.display_type = 'BOUNDS'
    del sphere[datablock.PROP_DISPLAY]  # as files written before the marker
    chosen = import_sample(str(SAMPLE))
    chosen.display_type = 'WIRE'  # a user's choice since: kept
    names = sphere.name, chosen.name
    blend = str(tmp_path / "old.blend")
    with render_geometry.suspended():  # no render meshes: not what this checks
        bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=blend)
    old, kept = (bpy.data.objects[name] for name in names)
    assert (old.display_type, old.show_bounds, old[datablock.PROP_DISPLAY]) == ('TEXTURED', False, 'TEXTURED')
    render_geometry.update([kept], force=True)
    assert kept.display_type == 'WIRE'  # its rows came: the user's display stays
