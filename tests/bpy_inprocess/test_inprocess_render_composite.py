"""`slim.render_preview(whole_scene=True)` in process, bpy 5.0.1: the
scene's other objects (Workbench) composited with the SLIM GPU passes by
depth (slim_addon/blender/render_composite.py), from the pixels: a red SLIM
sphere and a green cube half in front of it hide each other where each is
nearer; the depth conventions agree (planar camera depth on both sides);
the scene's settings and render visibility are restored; the OpenEXR reader
and the depth conversion on their own."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import import_sample, operator_call  # noqa: E402
from slim_addon.blender import render_composite, render_geometry  # noqa: E402
from slim_addon.core.formats.image import read_png  # noqa: E402
from slim_addon.core.errors import SlimError  # noqa: E402
from slim_verify.blender_runner import REPO, erode_mask  # noqa: E402

SIZE = 96
FRAME_UNITS = 2.8


def material(name, colour):
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = colour
    return mat


@pytest.fixture
def scene(empty_file):
    sphere = import_sample(str(REPO / "sample_models" / "sphere.slim"))
    sphere.data.materials.append(material("red", (0.8, 0.02, 0.02, 1.0)))
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(0.5, -0.5, 0.0))
    bpy.context.active_object.data.materials.append(material("green", (0.02, 0.8, 0.02, 1.0)))
    scene = bpy.context.scene
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0.0, -7.0, 0.0), (np.pi / 2, 0.0, 0.0)
    cam.data.sensor_fit, cam.data.sensor_height = 'VERTICAL', 20.0
    scene.camera = cam
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.display.shading.color_type = 'MATERIAL'
    scene.display.shading.light = 'FLAT'
    return scene, sphere


def test_whole_scene_preview_composites_by_depth(scene, tmp_path):
    scene, sphere = scene
    before = (scene.render.engine, scene.render.filepath, scene.render.image_settings.file_format)
    path = str(tmp_path / "whole.png")
    result, error = operator_call(bpy.ops.slim.render_preview, filepath=path, whole_scene=True)
    assert result == {'FINISHED'}, error
    assert (scene.render.engine, scene.render.filepath, scene.render.image_settings.file_format) == before
    assert not sphere.hide_render and not any(o.hide_render for o in scene.objects)
    assert not render_geometry.is_current(sphere.data, 0.0)  # the scene pass generated nothing
    image = read_png(path).astype(float) / 255.0
    red, green = image[..., 0] > image[..., 1] + 0.2, image[..., 1] > image[..., 0] + 0.2
    c = (np.arange(SIZE) + 0.5 - SIZE / 2) * FRAME_UNITS / SIZE
    radius = np.hypot(c[None, :], c[:, None])
    x = c[None, :].repeat(SIZE, 0)
    z = -c[:, None].repeat(SIZE, 1)
    in_cube = erode_mask((np.abs(x - 0.5 * 7 / 6.6) < 0.4 * 7 / 6.6) & (np.abs(z) < 0.4 * 7 / 6.6), 2)
    # Inside the cube's square: the sphere is nearer within 0.436 of the axis (0.50 on screen).
    near, far = in_cube & (radius < 0.42), in_cube & (radius > 0.58) & (radius < 0.95)
    assert near.sum() > 20 and far.sum() > 20
    assert red[near].mean() > 0.95, red[near].mean()
    assert green[far].mean() > 0.95, green[far].mean()
    assert red[erode_mask(radius < 0.9, 1) & ~erode_mask(in_cube, 0) & (x < 0)].mean() > 0.95
    plain = str(tmp_path / "slim.png")
    operator_call(bpy.ops.slim.render_preview, filepath=plain)
    alone = read_png(plain).astype(float) / 255.0
    assert (alone[..., 1] > alone[..., 0] + 0.2).sum() == 0  # no cube without whole_scene


def test_planar_depth_inverts_the_projection():
    n, f = 0.1, 100.0
    persp = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)], [0, 0, -1, 0]])
    depths = np.array([0.5, 3.0, 70.0])
    ndc = (persp[2, 2] * -depths + persp[2, 3]) / depths
    window = (ndc + 1) / 2
    assert np.allclose(render_composite.planar_depth(window, persp), depths, rtol=1e-6)
    ortho = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -2 / (f - n), -(f + n) / (f - n)], [0, 0, 0, 1]])
    window = ((ortho[2, 2] * -depths + ortho[2, 3]) + 1) / 2
    assert np.allclose(render_composite.planar_depth(window, ortho), depths)
    assert render_composite.planar_depth(np.array([1.0]), persp)[0] == np.inf


def test_exr_reader_refuses_what_it_cannot_read(tmp_path):
    path = tmp_path / "x.exr"
    path.write_bytes(b"not an exr")
    with pytest.raises(SlimError, match="not an OpenEXR"):
        render_composite.read_exr(str(path))


@pytest.mark.parametrize("whole_scene", [False, True])
def test_the_render_region_applies_as_in_f12(scene, tmp_path, whole_scene):
    """Ctrl+B's render region: outside it the preview is empty, inside it
    equals the preview without one; Crop to Render Region gives the region
    alone. The pixel rectangle is Blender's own: a Workbench F12 render
    with the same region covers exactly scene.render_border's pixels."""
    from slim_addon.blender import scene as scene_module

    scene, _ = scene
    scene.render.resolution_x = 101  # odd sizes: the fractions truncate
    full_path = str(tmp_path / "full.png")
    assert operator_call(bpy.ops.slim.render_preview, filepath=full_path, whole_scene=whole_scene)[0] == {'FINISHED'}
    full = read_png(full_path)
    render = scene.render
    render.use_border = True
    render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y = 0.237, 0.611, 0.155, 0.703
    x0, y0, x1, y1 = scene_module.render_border(render, 101, SIZE)
    rows = slice(SIZE - y1, SIZE - y0)
    for crop in (False, True):
        render.use_crop_to_border = crop
        path = str(tmp_path / f"border_{crop}.png")
        result, error = operator_call(bpy.ops.slim.render_preview, filepath=path, whole_scene=whole_scene)
        assert result == {'FINISHED'}, error
        image = read_png(path)
        inside = full[rows, x0:x1]
        assert (inside[..., 3] > 0).sum() > 100  # the region holds part of the scene
        if crop:
            assert np.array_equal(image, inside)
        else:
            assert image.shape == full.shape and np.array_equal(image[rows, x0:x1], inside)
            outside = np.ones(image.shape[:2], dtype=bool)
            outside[rows, x0:x1] = False
            assert not image[outside].any() and full[outside][..., 3].any()
    # Blender's own pixels for the same region: a Workbench render.
    render.use_crop_to_border, render.engine, render.film_transparent = False, 'BLENDER_WORKBENCH', False
    render.filepath = str(tmp_path / "workbench.png")
    render.image_settings.file_format, render.image_settings.color_mode = 'PNG', 'RGBA'
    bpy.ops.render.render(write_still=True)
    covered = np.argwhere(read_png(render.filepath)[..., 3] > 0)
    assert (covered[:, 0].min(), covered[:, 0].max() + 1) == (rows.start, rows.stop)
    assert (covered[:, 1].min(), covered[:, 1].max() + 1) == (x0, x1)


def test_an_empty_render_region_is_a_clear_error(scene, tmp_path):
    scene, _ = scene
    render = scene.render
    render.use_border = True
    render.border_min_x, render.border_max_x = 0.5, 0.501
    result, error = operator_call(bpy.ops.slim.render_preview, filepath=str(tmp_path / "x.png"))
    assert result == {'CANCELLED'} and "render border" in error and not (tmp_path / "x.png").exists()
