"""The viewport's frame cache and preview colour (blender/viewport.py) in
process, bpy 5.0.1, drawing into our own framebuffers as the draw handler
would: an unchanged redraw only composites (ObjectStats.cached) and gives
the same pixels, a change of view, data, options or size draws again, two
regions keep their own frames, a closed region's and a deleted object's
frames are freed, and the preview shades with the material's viewport
colour."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
gpu = pytest.importorskip("gpu")

from bpy_inprocess.bpy_lane import import_sample  # noqa: E402
from slim_addon.blender import viewport  # noqa: E402
from slim_addon.blender.gpu_context import ensure_gpu_context  # noqa: E402
from slim_addon.core.render import Camera  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

TORUS = str(REPO / "sample_models" / "torus.slim")
CACHE = viewport.CACHE


@pytest.fixture
def draw(empty_file, monkeypatch):
    """draw(size, distance, region) draws the view layer's SLIM objects into
    a fresh size x size framebuffer; returns (stats, RGBA pixels)."""
    ensure_gpu_context()
    CACHE.free()
    monkeypatch.setattr(viewport, "_redraw_stats_panels", lambda: None)

    def run(size=48, distance=2.0, region="a", scene_depth=1.0):
        cam = Camera.framing((0, 0, 0), distance, width=size, height=size)
        color = gpu.types.GPUTexture((size, size), format='RGBA32F')
        depth = gpu.types.GPUTexture((size, size), format='DEPTH_COMPONENT32F')
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
        with framebuffer.bind():
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=scene_depth)
            gpu.state.viewport_set(0, 0, size, size)
            stats = viewport.draw_view(bpy.context.view_layer, None, cam.view_matrix(), cam.projection_matrix(),
                                       size, size, region_key=region)
            pixels = framebuffer.read_color(0, 0, size, size, 4, 0, 'FLOAT')
            zbuf = framebuffer.read_depth(0, 0, size, size)
        pixels.dimensions = size * size * 4
        zbuf.dimensions = size * size
        run.depth = np.array(zbuf, dtype=np.float32)
        return stats, np.array(pixels, dtype=np.float32).reshape(size, size, 4)

    yield run
    CACHE.free()


def test_an_unchanged_redraw_only_composites(draw):
    torus = import_sample(TORUS)
    [stats], first = draw()
    assert not stats.cached and (first[..., 3] > 0).sum() > 100
    assert viewport.stats_for(torus).cached is False
    [stats], again = draw()
    assert stats.cached and viewport.stats_for(torus).cached and np.array_equal(again, first)
    assert not draw(distance=2.5)[0][0].cached  # the view
    assert draw(distance=2.5)[0][0].cached
    torus.location = (0.2, 0.0, 0.0)  # the object moved: its model-view changed
    bpy.context.view_layer.update()  # as before every redraw in Blender
    assert not draw(distance=2.5)[0][0].cached
    torus.slim.shading = 'normal'  # the options
    assert not draw(distance=2.5)[0][0].cached
    assert not draw(size=56, distance=2.5)[0][0].cached  # the region's size
    torus.slim.lod_error_pixels *= 8  # a coarser cut: the drawn set
    [stats], _ = draw(size=56, distance=2.5)
    assert not stats.cached


def test_other_objects_moving_keep_the_frame(draw):
    import_sample(TORUS)
    bpy.ops.mesh.primitive_cube_add(location=(0.0, 0.0, 5.0))
    draw()
    bpy.context.active_object.location.x += 1.0
    bpy.context.view_layer.update()
    assert draw()[0][0].cached


def test_scene_depth_rejection_keeps_the_viewport_image(draw, monkeypatch):
    """With the scene's depth behind and in front of parts of the torus:
    the same pixels and depth with rejection on and off; on, a depsgraph
    update draws again (the scene may have changed)."""
    import_sample(TORUS)
    _, full = draw()
    hit = full[..., 3].reshape(-1) > 0
    walls = np.quantile(draw.depth[hit], [0.25, 0.5, 0.75])
    for wall in walls:
        CACHE.free()
        monkeypatch.setattr(viewport, "SCENE_DEPTH_REJECTION", False)
        _, off = draw(scene_depth=wall)
        depth_off = draw.depth
        CACHE.free()
        monkeypatch.setattr(viewport, "SCENE_DEPTH_REJECTION", True)
        [stats], on = draw(scene_depth=wall)
        assert np.array_equal(on, off) and np.array_equal(draw.depth, depth_off)
        assert 50 < (on[..., 3] > 0).sum() < hit.sum() - 50  # the wall hides part of the torus
        assert draw(scene_depth=wall)[0][0].cached
        bpy.context.view_layer.update()  # nothing changed, but a depsgraph update came
        CACHE.on_depsgraph_update(bpy.context.evaluated_depsgraph_get())
        assert not draw(scene_depth=wall)[0][0].cached


def test_two_regions_keep_their_frames_and_closed_ones_go(draw):
    torus = import_sample(TORUS)
    draw(size=48, region="left")
    draw(size=64, region="right")
    renderer = CACHE.renderer()
    assert sorted(renderer.scratch_sizes) == [(48, 48), (64, 64)]
    for _ in range(2):  # alternate draws: both from their slots
        assert draw(size=48, region="left")[0][0].cached
        assert draw(size=64, region="right")[0][0].cached
    # A new region makes the cache look for closed ones: in background mode
    # no window shows a 3D view, so both regions count as closed.
    CACHE.note_region("new")
    assert renderer.slot_keys == [] and renderer.scratch_sizes == []
    draw(size=48, region="left")
    assert renderer.slot_keys == [("left", torus.session_uid)]
    bpy.data.objects.remove(torus)
    bpy.context.view_layer.update()  # the cache's depsgraph handler
    assert renderer.slot_keys == []


def test_the_preview_takes_the_material_viewport_colour(draw):
    torus = import_sample(TORUS)
    torus.slim.color = (0.8, 0.8, 0.8)
    [stats], grey = draw()
    assert viewport.options_for(torus).base_color == pytest.approx((0.8, 0.8, 0.8))
    material = bpy.data.materials.new("red")
    material.diffuse_color = (0.9, 0.05, 0.05, 1.0)
    torus.data.materials.append(material)
    assert viewport.options_for(torus).base_color == pytest.approx((0.9, 0.05, 0.05))
    [stats], red = draw()
    assert not stats.cached  # the colour is part of the frame
    hit = red[..., 3] > 0
    assert hit.sum() > 100 and np.array_equal(hit, grey[..., 3] > 0)
    r, g = red[hit, 0].mean(), red[hit, 1].mean()
    assert r > 3 * g and abs(grey[hit, 0].mean() - grey[hit, 1].mean()) < 1e-3
