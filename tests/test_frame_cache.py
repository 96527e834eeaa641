"""What a frame leaves out (slim_addon/blender/gpu_renderer.py, gpu_targets.py)
in process, bpy 5.0.1 on llvmpipe: a slot's frame is reused only while the
model version, drawn set, matrices, options and size stay the same; two
slots of different sizes keep their own targets; passes run on the
object's screen rectangle give the same pixels (read back and composited)
as full-frame passes; the shader variant follows the drawn set's highest
degree. bench/section_frames.py measures what these save."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from slim_addon.core.render import raycast  # noqa: E402
from slim_addon.core.render.camera import Camera  # noqa: E402
from slim_addon.core.render.options import RenderOptions  # noqa: E402
from test_gpu_cases import buffer_metrics, failures, framing, mixed_degree_model, sample  # noqa: E402


def _args(cam: Camera):
    return cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height


def test_a_frame_is_reused_only_while_nothing_changes(renderer):
    model = sample("sphere.slim")
    cam = framing(model, 64, 48)
    gm = renderer.model("cache", 1, model)
    first = renderer.render(gm, *_args(cam), slot="a")
    pixels = renderer.read_buffers("a")
    again = renderer.render(gm, *_args(cam), slot="a")
    assert not first["cached"] and again["cached"] and again["drawn_nodes"] == first["drawn_nodes"]
    assert again["ms_per_pass"] == {}  # no pass ran
    reused = renderer.read_buffers("a")
    assert all(np.array_equal(reused[k], pixels[k]) for k in pixels)

    def cached(*args, **kw):
        return renderer.render(*args, slot="a", **kw)["cached"]

    moved = framing(model, 64, 48, direction=(0.3, -1.0, 0.4))
    assert not cached(gm, *_args(moved))  # the view
    assert not cached(gm, *_args(cam))  # ... and back: a slot holds one frame
    assert cached(gm, *_args(cam))
    assert not cached(gm, *_args(cam), RenderOptions(shading="normal"))  # the options
    assert not cached(gm, *_args(cam), RenderOptions(base_color=(1.0, 0.2, 0.1)))
    assert not cached(gm, *_args(cam), node_ids=gm.leaf_ids[::2])  # the drawn set
    assert not cached(gm, *_args(cam))
    bigger = framing(model, 80, 48)
    assert not cached(gm, *_args(bigger))  # the size
    gm2 = renderer.model("cache", 2, model)  # the data (a new version of the mesh)
    assert not cached(gm2, *_args(bigger))
    assert cached(gm2, *_args(bigger))
    assert not renderer.render(gm2, *_args(bigger))["cached"]  # no slot: never reused
    assert not renderer.render(gm2, *_args(bigger), slot="a", raster_only=True)["cached"]


def test_two_sizes_keep_their_own_targets(renderer):
    model = sample("sphere.slim")
    small, large = framing(model, 48, 40), framing(model, 72, 56)
    gm = renderer.model("views", 1, model)
    renderer.release_slots(lambda key: True)
    renderer.render(gm, *_args(small), slot=("left", 1))
    renderer.render(gm, *_args(large), slot=("right", 1))
    textures = {key: renderer._pool.slots[key].color for key in renderer.slot_keys}
    scratch = dict(renderer._pool.scratch_sets)
    assert sorted(renderer.scratch_sizes) == [(48, 40), (72, 56)]
    for _ in range(2):  # alternate draws: every frame from its slot, nothing reallocated
        assert renderer.render(gm, *_args(small), slot=("left", 1))["cached"]
        assert renderer.render(gm, *_args(large), slot=("right", 1))["cached"]
    small2 = framing(model, 48, 40, direction=(0.2, -1.0, 0.3))
    renderer.render(gm, *_args(small2), slot=("left", 1))  # a new view in the same region
    assert {key: renderer._pool.slots[key].color for key in renderer.slot_keys} == textures
    assert renderer._pool.scratch_sets == scratch
    assert not failures(buffer_metrics(renderer.read_buffers(("left", 1)), raycast.render(model, small2),
                                       model.diagonal()))
    assert not failures(buffer_metrics(renderer.read_buffers(("right", 1)), raycast.render(model, large),
                                       model.diagonal()))
    renderer.release_slots(lambda key: key[0] == "right")  # the view was closed
    assert renderer.slot_keys == [("left", 1)] and renderer.scratch_sizes == [(48, 40)]
    renderer.release("views")  # the mesh is gone: its frames too
    assert renderer.slot_keys == []


def _composite(renderer, slot, cam, scene_depth: float):
    import gpu

    color = gpu.types.GPUTexture((cam.width, cam.height), format="RGBA32F")
    depth = gpu.types.GPUTexture((cam.width, cam.height), format="DEPTH_COMPONENT32F")
    fb = gpu.types.GPUFrameBuffer(color_slots=(color,), depth_slot=depth)
    with fb.bind():
        fb.clear(color=(0.0, 0.0, 1.0, 1.0), depth=scene_depth)
        gpu.state.viewport_set(0, 0, cam.width, cam.height)
        renderer.composite_to_viewport(slot)
        out = fb.read_color(0, 0, cam.width, cam.height, 4, 0, "FLOAT")
        zbuf = fb.read_depth(0, 0, cam.width, cam.height)
    out.dimensions = cam.width * cam.height * 4
    zbuf.dimensions = cam.width * cam.height
    return np.array(out, dtype=np.float32), np.array(zbuf, dtype=np.float32)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_passes_on_the_screen_rectangle_give_the_same_pixels(renderer, projection):
    model = mixed_degree_model()
    # Zoomed out and moved off centre: its rectangle is part of the frame.
    cam = framing(model, 128, 96, projection)
    lo, hi = model.bounds(leaves_only=True)
    size = float(np.linalg.norm(hi - lo))
    view, proj = cam.view_matrix().copy(), cam.projection_matrix().copy()
    view[0, 3] += 0.15 * size
    view[1, 3] -= 0.05 * size
    proj[:2] *= 0.55
    gm = renderer.model("crop", 1, model)
    full = renderer.render(gm, view, proj, cam.width, cam.height, slot="full")
    cropped = renderer.render(gm, view, proj, cam.width, cam.height, slot="crop", crop=True)
    x, y, w, h = cropped["rect"]
    assert full["rect"] == (0, 0, 128, 96) and w * h < 0.6 * 128 * 96 and (x, y) != (0, 0)
    a, b = renderer.read_buffers("full"), renderer.read_buffers("crop")
    assert a["mask"].sum() > 200, a["mask"].sum()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    for scene_depth in (1.0, 0.9):  # composited over an empty and a filled depth buffer
        (ca, za), (cb, zb) = _composite(renderer, "full", cam, scene_depth), _composite(renderer, "crop", cam,
                                                                                       scene_depth)
        assert np.array_equal(ca, cb) and np.array_equal(za, zb)


def _window_depth(cam: Camera, buffers: dict) -> np.ndarray:
    """The window depth of each hit pixel (as the composite writes it)."""
    hits = buffers["mask"]
    pos = np.concatenate([buffers["position"][hits].astype(np.float64), np.ones((hits.sum(), 1))], axis=1)
    clip = pos @ (cam.projection_matrix() @ cam.view_matrix()).T
    return 0.5 * clip[:, 2] / clip[:, 3] + 0.5


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_scene_depth_rejection_keeps_the_composite(renderer, projection):
    """A wall through the middle of the sphere: the composite over that wall
    is the same to the bit with and without rejection, the visible pixels'
    buffers are the same, and a wall in front of everything leaves nothing
    to compute (pass 1 rejects every node)."""
    from slim_addon.blender.gpu_targets import float_texture

    model = sample("sphere.slim")
    cam = framing(model, 80, 72, projection)
    gm = renderer.model("scene", 1, model)
    plain = renderer.render(gm, *_args(cam), slot="plain")
    full = renderer.read_buffers("plain")
    window = _window_depth(cam, full)
    wall = float(np.median(window))

    def scene(depth):
        return float_texture(np.full((cam.height, cam.width, 1), depth, dtype=np.float32), "R32F")

    walled = renderer.render(gm, *_args(cam), slot="wall", scene_depth=scene(wall), scene_key=("wall", wall))
    assert walled["scene_depth"] and not plain["scene_depth"]
    got = renderer.read_buffers("wall")
    front = np.zeros_like(full["mask"])
    front[full["mask"]] = window < wall
    assert front.sum() > 100 and got["mask"].sum() <= full["mask"].sum()
    for key in full:
        assert np.array_equal(got[key][front], full[key][front]), key
    for depth in (wall, 1.0):
        (ca, za), (cb, zb) = _composite(renderer, "plain", cam, wall), _composite(renderer, "wall", cam, wall)
        assert np.array_equal(ca, cb) and np.array_equal(za, zb)
    again = renderer.render(gm, *_args(cam), slot="wall", scene_depth=scene(wall), scene_key=("wall", wall))
    assert again["cached"]  # the same scene depth: reused
    moved = renderer.render(gm, *_args(cam), slot="wall", scene_depth=scene(wall), scene_key=("wall", 2))
    assert not moved["cached"]  # another scene depth: drawn again
    assert not renderer.render(gm, *_args(cam), slot="wall", scene_depth=scene(wall))["cached"]  # no key
    # A wall close to the eye, in front of every support: nothing computed.
    near_cam = replace(cam, near=0.05 * cam.near)
    clip = near_cam.projection_matrix() @ np.array([0.0, 0.0, -0.1 * cam.near, 1.0])
    renderer.render(gm, *_args(near_cam), slot="near")
    assert renderer.read_buffers("near")["mask"].sum() == full["mask"].sum()
    renderer.render(gm, *_args(near_cam), slot="near", scene_depth=scene(0.5 * clip[2] / clip[3] + 0.5))
    assert not renderer.read_buffers("near")["mask"].any()


def test_the_variant_follows_the_drawn_sets_highest_degree(renderer):
    model = mixed_degree_model()
    cam = framing(model, 80, 64)
    gm = renderer.model("degree", 1, model)
    planes = np.flatnonzero(model.degrees == 1)
    stats = renderer.render(gm, *_args(cam), node_ids=planes)
    assert stats["max_degree"] == 3 and stats["drawn_max_degree"] == 1
    got = renderer.read_buffers()
    assert got["mask"].sum() > 100
    ref = raycast.render(model, cam, node_ids=planes)
    assert not failures(buffer_metrics(got, ref, model.diagonal()))
    assert renderer.render(gm, *_args(cam))["drawn_max_degree"] == 3
