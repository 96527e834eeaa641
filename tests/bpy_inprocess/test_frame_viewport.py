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

    def run(size=48, distance=2.0, region="a", scene_depth=1.0, wall=None, clip_planes=None):
        """wall: (x, y, width, height, depth, colour) of a rectangle (y from
        the bottom) drawn into the scene before the SLIM objects."""
        cam = Camera.framing((0, 0, 0), distance, width=size, height=size)
        color = gpu.types.GPUTexture((size, size), format='RGBA32F')
        depth = gpu.types.GPUTexture((size, size), format='DEPTH_COMPONENT32F')
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
        with framebuffer.bind():
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=scene_depth)
            if wall is not None:
                gpu.state.scissor_test_set(True)
                gpu.state.scissor_set(*wall[:4])
                framebuffer.clear(color=wall[5], depth=wall[4])
                gpu.state.scissor_test_set(False)
            gpu.state.viewport_set(0, 0, size, size)
            stats = viewport.draw_view(bpy.context.view_layer, None, cam.view_matrix(), cam.projection_matrix(),
                                       size, size, region_key=region, clip_planes=clip_planes)
            pixels = framebuffer.read_color(0, 0, size, size, 4, 0, 'FLOAT')
            zbuf = framebuffer.read_depth(0, 0, size, size)
        pixels.dimensions = size * size * 4
        zbuf.dimensions = size * size
        run.depth = np.array(zbuf, dtype=np.float32)
        run.camera = cam
        return stats, np.array(pixels, dtype=np.float32).reshape(size, size, 4)

    yield run
    CACHE.free()


def test_the_clipping_region_cuts_a_moved_object_in_world_space(draw):
    """Alt+B's world planes reach the passes in the object's own space: every
    composited pixel, unprojected from the depth buffer, lies inside them;
    a real part is cut away; the frame is kept per region of planes; an
    object entirely outside them costs no pass."""
    from slim_addon.core.render import clip_region

    torus = import_sample(TORUS)
    torus.location = (0.15, -0.1, 0.05)
    torus.rotation_euler = (0.6, 0.3, -0.4)
    torus.scale = (1.0, 0.8, 1.2)
    bpy.context.view_layer.update()
    size = 64
    _, whole = draw(size=size)
    planes = clip_region.as_planes([[-1.0, 0.2, 0.1, 0.1], [0.1, 1.0, 0.3, 0.25]])
    [stats], cut = draw(size=size, clip_planes=planes)
    assert not stats.cached
    hit = cut[..., 3] > 0
    assert 100 < hit.sum() < 0.8 * (whole[..., 3] > 0).sum()
    cam = draw.camera
    rows, cols = np.nonzero(hit)
    ndc = np.stack([(cols + 0.5) / size * 2 - 1, (rows + 0.5) / size * 2 - 1,
                    2.0 * draw.depth.reshape(size, size)[rows, cols] - 1, np.ones(len(rows))], axis=1)
    world = ndc @ np.linalg.inv(cam.projection_matrix() @ cam.view_matrix()).T
    world = world[:, :3] / world[:, 3:]
    signed = world @ planes[:, :3].T + planes[:, 3]
    assert signed.min() > -0.01, "a composited point lies outside the clipping region"
    assert draw(size=size, clip_planes=planes)[0][0].cached  # the same planes: the kept frame
    assert not draw(size=size)[0][0].cached  # Alt+B off again
    far_away = clip_region.as_planes([[1.0, 0.0, 0.0, -50.0]])
    [stats], empty = draw(size=size, clip_planes=far_away)
    assert stats.culled and not (empty[..., 3] > 0).any()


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
    the same pixels and depth with rejection on and off, the nodes behind
    the wall not drawn; an unchanged redraw reads no depth, a depsgraph
    update reads it again but keeps the frame while the visible set stays
    the same."""
    import_sample(TORUS)
    _, full = draw()
    hit = full[..., 3].reshape(-1) > 0
    walls = np.quantile(draw.depth[hit], [0.25, 0.5, 0.75])
    for wall in walls:
        CACHE.free()
        monkeypatch.setattr(viewport, "SCENE_DEPTH_REJECTION", False)
        [stats], off = draw(scene_depth=wall)
        depth_off, cut = draw.depth, stats.drawn_nodes
        assert stats.occluded == 0
        CACHE.free()
        monkeypatch.setattr(viewport, "SCENE_DEPTH_REJECTION", True)
        [stats], on = draw(scene_depth=wall)
        assert np.array_equal(on, off) and np.array_equal(draw.depth, depth_off)
        assert 50 < (on[..., 3] > 0).sum() < hit.sum() - 50  # the wall hides part of the torus
        assert stats.occluded > 0 and stats.drawn_nodes + stats.occluded == cut
        reads = CACHE.occlusion.depth_reads
        assert draw(scene_depth=wall)[0][0].cached and CACHE.occlusion.depth_reads == reads
        bpy.context.view_layer.update()  # nothing changed, but a depsgraph update came
        CACHE.on_depsgraph_update(bpy.context.evaluated_depsgraph_get())
        [stats], again = draw(scene_depth=wall)
        assert CACHE.occlusion.depth_reads == reads + 1
        assert stats.cached and np.array_equal(again, on)


def test_an_object_behind_a_wall_costs_no_pass(draw):
    """A wall in front of the whole torus: no node drawn, no renderer
    made, the wall's pixels and depth untouched; the wall moving behind
    the torus draws it again."""
    torus = import_sample(TORUS)
    _, full = draw()
    hit = full[..., 3] > 0
    front = float(draw.depth[hit.reshape(-1)].min()) * 0.5
    CACHE.free()
    grey = (0.3, 0.3, 0.3, 1.0)
    [stats], pixels = draw(wall=(0, 0, 48, 48, front, grey))
    assert stats.drawn_nodes == 0 and stats.occluded > 100 and not stats.culled and stats.frames == 1
    assert not CACHE.has_renderer  # no GPU pass, not even a renderer
    assert np.array_equal(pixels, np.broadcast_to(np.float32(grey), pixels.shape))
    assert np.all(draw.depth == np.float32(front))
    assert viewport.stats_for(torus).occluded == stats.occluded
    bpy.context.view_layer.update()  # in Blender the wall moving comes with a depsgraph update
    CACHE.on_depsgraph_update(bpy.context.evaluated_depsgraph_get())
    [stats], pixels = draw(wall=(0, 0, 48, 48, 1.0, grey))  # the same wall behind the torus
    assert stats.occluded == 0 and stats.drawn_nodes > 100
    assert np.array_equal(pixels[..., 3] > 0, np.ones(hit.shape, dtype=bool))
    assert np.array_equal(pixels[hit], full[hit])


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_a_half_hidden_object_shows_the_same_visible_part(draw, monkeypatch, projection):
    """A wall in front of the torus over the left half of the region: the
    frame with rejection equals the one without to the bit (the wall's
    pixels untouched, the visible half the same), with fewer nodes drawn."""
    import_sample(TORUS)
    if projection == "orthographic":
        monkeypatch.setattr(Camera, "framing", _orthographic_framing)
    _, full = draw()
    front = float(draw.depth[(full[..., 3] > 0).reshape(-1)].min()) * 0.5
    grey = (0.3, 0.3, 0.3, 1.0)
    frames = {}
    for on in (False, True):
        CACHE.free()
        monkeypatch.setattr(viewport, "SCENE_DEPTH_REJECTION", on)
        [stats], pixels = draw(wall=(0, 0, 24, 48, front, grey))
        frames[on] = (stats.drawn_nodes, stats.occluded, pixels, draw.depth.copy())
    (drawn_off, occ_off, off, depth_off), (drawn_on, occ_on, on, depth_on) = frames[False], frames[True]
    assert occ_off == 0 and occ_on > 50 and drawn_on + occ_on == drawn_off
    assert np.array_equal(on, off) and np.array_equal(depth_on, depth_off)
    visible = on[:, 24:, 3] > 0  # the right half, row 0 at the bottom
    assert visible.sum() > 100 and np.all(on[:, :24] == np.float32(grey))


def test_one_depth_read_per_frame_over_the_objects_only(draw):
    """Two objects: one read of the depth per drawn frame, before either is
    composited, covering their screen area, not the whole region."""
    left = import_sample(TORUS)
    right = import_sample(TORUS)
    left.scale = right.scale = (0.25, 0.25, 0.25)
    left.location, right.location = (-0.5, 0.0, 0.0), (0.5, 0.0, 0.0)
    bpy.context.view_layer.update()
    reads = CACHE.occlusion.depth_reads
    stats, _ = draw(size=96, distance=2.0)
    assert len(stats) == 2 and all(s.drawn_nodes > 0 for s in stats)
    assert CACHE.occlusion.depth_reads == reads + 1
    assert 0 < CACHE.occlusion.pixels_read < 0.8 * 96 * 96


_perspective_framing = Camera.framing


def _orthographic_framing(center, radius, width=512, height=512, **kw):
    return _perspective_framing(center, radius, width, height, projection="orthographic", **kw)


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
