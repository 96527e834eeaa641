"""The viewport's cache (blender/viewport.py, one ViewportCache) in process,
bpy 5.0.1, drawing into our own offscreen framebuffer (draw handlers never
fire without a UI): nothing is allocated without SLIM objects, a redraw
uploads nothing, panels are tagged only when the shown counts change,
deletion, undo and unregister drop what they should. The full drawing
checks (compositing, transforms, visibility) run in
tests/test_blender_viewport.py on bpy 5.0.1, 4.2 and the 4.3 binary."""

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
SIZE = 48
CACHE = viewport.CACHE


@pytest.fixture
def frame(empty_file, monkeypatch):
    """draw(distance) draws the view layer's SLIM objects from `distance`
    into a fresh framebuffer; returns (stats, alpha-covered pixels).
    `tagged` counts the panel redraw requests."""
    ensure_gpu_context()
    CACHE.free()
    tagged = []
    monkeypatch.setattr(viewport, "_redraw_stats_panels", lambda: tagged.append(True))

    def draw(distance=2.0):
        cam = Camera.framing((0, 0, 0), distance, width=SIZE, height=SIZE)
        color = gpu.types.GPUTexture((SIZE, SIZE), format='RGBA32F')
        depth = gpu.types.GPUTexture((SIZE, SIZE), format='DEPTH_COMPONENT32F')
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
        with framebuffer.bind():
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.viewport_set(0, 0, SIZE, SIZE)
            stats = viewport.draw_view(bpy.context.view_layer, None, cam.view_matrix(), cam.projection_matrix(),
                                       SIZE, SIZE)
            pixels = framebuffer.read_color(0, 0, SIZE, SIZE, 4, 0, 'FLOAT')
        pixels.dimensions = SIZE * SIZE * 4
        return stats, int((np.array(pixels).reshape(-1, 4)[:, 3] > 0).sum())

    draw.tagged = tagged
    yield draw
    CACHE.free()


def test_nothing_is_allocated_without_slim_objects(frame):
    bpy.ops.mesh.primitive_cube_add()
    stats, pixels = frame()
    assert stats == [] and pixels == 0
    assert not CACHE.has_renderer and CACHE.slim_refs == [] and frame.tagged == []


def test_a_redraw_uploads_nothing_and_tags_panels_only_on_change(frame):
    torus = import_sample(TORUS)
    [stats], pixels = frame()
    near = stats.drawn_nodes  # stats is updated in place by later frames
    assert near > 0 and pixels > 100 and stats.error == ""
    uploads, tags = CACHE.renderer().upload_count, len(frame.tagged)
    assert uploads == 1 and tags == 1  # the first frame changes what the panel shows
    frame()
    assert CACHE.renderer().upload_count == uploads and len(frame.tagged) == tags  # same view, same counts
    [far], _ = frame(distance=12.0)
    assert far is stats and far.drawn_nodes < near  # a coarser cut from far away ...
    assert len(frame.tagged) == tags + 1 and CACHE.renderer().upload_count == uploads  # ... shown, not uploaded
    assert viewport.stats_for(torus) is far and far.frames == 3


def test_deleting_an_object_drops_its_entries(frame):
    torus = import_sample(TORUS)
    frame()
    mesh_uid, object_uid = torus.data.session_uid, torus.session_uid
    assert mesh_uid in CACHE.models and object_uid in CACHE.cutters and object_uid in CACHE.stats
    bpy.data.objects.remove(torus)
    bpy.context.view_layer.update()  # the cache's depsgraph handler
    assert mesh_uid not in CACHE.models and object_uid not in CACHE.cutters and object_uid not in CACHE.stats


def test_undo_invalidates_and_the_next_frame_reads_again(frame):
    import_sample(TORUS)
    frame()
    epoch = CACHE.epoch
    bpy.ops.ed.undo_push(message="drawn")
    bpy.data.objects["torus"].location = (0.1, 0.0, 0.0)
    bpy.ops.ed.undo_push(message="moved")
    bpy.ops.ed.undo()  # the undo_post handler
    assert CACHE.epoch == epoch + 1 and CACHE.models == {} and CACHE.cutters == {}
    uploads = CACHE.renderer().upload_count
    [stats], pixels = frame()
    assert stats.drawn_nodes > 0 and pixels > 100 and CACHE.renderer().upload_count == uploads + 1


def test_a_corrupt_block_is_reported_not_drawn(frame):
    torus = import_sample(TORUS)
    torus.data.attributes.remove(torus.data.attributes["slim_k03"])
    [stats], pixels = frame()
    assert pixels == 0 and stats.drawn_nodes == 0 and "slim_k03" in stats.error
    assert viewport.stats_for(torus).error == stats.error


def test_free_drops_everything(frame):
    import_sample(TORUS)
    frame()
    CACHE.free()
    assert (CACHE.models, CACHE.cutters, CACHE.stats, CACHE.sphere_batches) == ({}, {}, {}, {})
    assert not CACHE.has_renderer and CACHE.slim_refs is None
