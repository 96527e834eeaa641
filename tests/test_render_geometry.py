"""SLIM objects in Blender's own renders, from the pixels: the Blender 4.3
binary (`blender -b`, the chroot) and bpy 5.0.1 each run
blender_scripts/slim_render_geometry.py (a red SLIM sphere, a green cube half
in front, camera, sun; F12 with Cycles, EEVEE and Workbench; the GPU preview;
changed data; a three-frame animation; save), then render the saved file in
a clean profile without the add-on (blender_scripts/slim_render_plain.py).
The in-process checks of the data block and handlers are in
tests/bpy_inprocess/test_inprocess_render_geometry.py."""

from __future__ import annotations

import numpy as np
import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_render_geometry.py"
PLAIN = REPO / "tests" / "blender_scripts" / "slim_render_plain.py"
SIZE = 256
FRAME_UNITS = 2.8  # the camera frame's height at the sphere's centre (see the script)
ENGINES = ("cycles", "eevee", "workbench")
# EEVEE's first render compiles its shaders: about 2.5 minutes on the software
# GL of a loaded 2-core machine, so it runs in the Blender binary's lane only.
LANE_ENGINES = {"4.3": ENGINES, "bpy-5.0": ("cycles", "workbench")}


def lanes():
    yield pytest.param("4.3", marks=pytest.mark.blender_binary, id="blender-4.3")
    yield pytest.param("bpy-5.0", id="bpy-5.0")


def run(lane, script, *args, out_dir, binds=()):
    if lane == "4.3":
        reason = blender_runner.chroot_missing_reason("4.3")
        if reason:
            pytest.skip(reason)
        return blender_runner.run_blender(script, *args, out_dir=out_dir, binds=binds, timeout=900).check()
    reason = blender_runner.venv_missing_reason(blender_runner.VENV50)
    if reason:
        pytest.skip(reason)
    return blender_runner.run_bpy(script, *args, out_dir=out_dir, timeout=900).check()


def coverage(image) -> np.ndarray:
    return image[..., 3] > 0.5


def iou(a, b) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def screen_radius() -> np.ndarray:
    """Each pixel's distance from the image centre, in units at the sphere's centre plane."""
    c = (np.arange(SIZE) + 0.5 - SIZE / 2) * FRAME_UNITS / SIZE
    return np.hypot(c[None, :], c[:, None])


@pytest.fixture(scope="module", params=list(lanes()))
def rendered(request, tmp_path_factory):
    lane = request.param
    out = tmp_path_factory.mktemp(f"renders-{lane}")
    report = run(lane, SCRIPT, "repo", SIZE, ",".join(LANE_ENGINES[lane]), out_dir=out / "out").json()
    plain = run(lane, PLAIN, out / "out" / "farm.blend", SIZE, out_dir=out / "plain", binds=(out / "out",)).json()
    print(lane, "timings (s, a loaded 2-core machine):",
          {k: round(v, 2) for k, v in report["timings"].items()})
    load = lambda name, where="out": np.load(out / where / f"{name}.npy")  # noqa: E731
    return lane, report, plain, load


def test_the_first_render_generates_once_and_the_engines_share_it(rendered):
    _, r, _, _ = rendered
    assert r["stale_before"] == ["sphere"]
    assert r["calls_after_engines"] == 1  # every engine's renders, one polygonization
    assert r["render_vertices"] > 200 and r["render_faces"] > r["render_vertices"]


@pytest.mark.parametrize("engine", ENGINES)
def test_the_surface_renders_in_its_material_colour_with_the_preview_silhouette(rendered, engine):
    lane, r, _, load = rendered
    if engine not in LANE_ENGINES[lane]:
        pytest.skip(f"{engine} runs in another lane (LANE_ENGINES)")
    image = load(f"{engine}_sphere")
    mask = coverage(image)
    assert mask.sum() > 0.2 * SIZE * SIZE
    inner = blender_runner.erode_mask(mask, 2)
    rgb = image[inner][:, :3]
    assert np.median(rgb[:, 0]) > 2.5 * max(np.median(rgb[:, 1]), np.median(rgb[:, 2]), 0.01), np.median(rgb, 0)
    assert r["preview"][0] == ["FINISHED"], r["preview"]
    preview = coverage(load("preview"))
    score = iou(mask, preview)
    print(engine, f"IoU with the GPU preview {score:.4f}")
    assert score >= 0.98, score


@pytest.mark.parametrize("engine", ENGINES)
def test_the_cube_and_the_surface_hide_each_other(rendered, engine):
    lane, _, _, load = rendered
    if engine not in LANE_ENGINES[lane]:
        pytest.skip(f"{engine} runs in another lane (LANE_ENGINES)")
    sphere, cube, both = coverage(load(f"{engine}_sphere")), coverage(load(f"{engine}_cube")), load(f"{engine}_both")
    overlap = blender_runner.erode_mask(sphere & cube, 2)
    assert overlap.sum() > 0.02 * SIZE * SIZE
    red = both[..., 0] > both[..., 1]
    # The cube's front face (y = -0.9) is behind the sphere's front where it is
    # within 0.436 of the axis (0.50 on screen): there the sphere hides the cube.
    radius = screen_radius()
    near, far = overlap & (radius < 0.42), overlap & (radius > 0.58)
    assert near.sum() > 100 and far.sum() > 100
    assert red[near].mean() > 0.97, red[near].mean()
    assert (~red[far]).mean() > 0.97, (~red[far]).mean()
    assert red[blender_runner.erode_mask(sphere & ~cube, 2)].mean() > 0.97
    assert (~red[blender_runner.erode_mask(cube & ~sphere, 2)]).mean() > 0.97


def test_whole_scene_preview_composites_the_cube_by_depth(rendered):
    _, r, _, load = rendered
    result, message, generated, engine = r["preview_whole"]
    assert result == ["FINISHED"], message
    assert generated == 0 and engine == "CYCLES"  # no render mesh made; the scene's engine restored
    sphere, cube = coverage(load("workbench_sphere")), coverage(load("workbench_cube"))
    whole = load("preview_whole")
    red = whole[..., 0] > whole[..., 1]
    overlap = blender_runner.erode_mask(sphere & cube, 2)
    radius = screen_radius()
    near, far = overlap & (radius < 0.42), overlap & (radius > 0.58)
    assert red[near].mean() > 0.97, red[near].mean()
    assert (~red[far]).mean() > 0.97, (~red[far]).mean()
    assert iou(coverage(whole), sphere | cube) > 0.97


def test_changed_data_renders_the_new_surface(rendered):
    _, r, _, load = rendered
    assert r["stale_after_edit"] == ["sphere"]
    before, after = coverage(load("workbench_sphere")), coverage(load("workbench_changed"))
    assert 0.40 < after.sum() / before.sum() < 0.60  # scaled by 0.7: area by 0.49


def test_three_frames_of_a_moving_object_reuse_the_geometry(rendered):
    _, r, _, load = rendered
    frames = load("animation")
    assert frames.shape == (3, SIZE, SIZE, 4) and r["animation_calls"] == 0
    cols = np.arange(SIZE)
    centres = [float((coverage(f).sum(0) * cols).sum() / coverage(f).sum()) for f in frames]
    step = 1.0 * SIZE / FRAME_UNITS * 0.5  # 0.5 units per frame, a bit more on screen (perspective)
    assert centres[1] - centres[0] == pytest.approx(centres[2] - centres[1], rel=0.05)
    assert step * 0.95 < centres[1] - centres[0] < step * 1.3, (centres, step)


def test_the_saved_file_renders_the_same_without_the_add_on(rendered):
    _, r, plain, load = rendered
    assert r["save_calls"] == 1 and r["save_render_calls"] == 1  # saved current; the render reused it
    assert plain["addon_loaded"] == [] and plain["object_slim_property"] is False
    assert plain["sphere_faces"] == r["saved_faces"] and plain["frame"] == 2
    saved, farm = load("workbench_saved"), load("plain", "plain")
    assert coverage(saved).sum() > 0.1 * SIZE * SIZE
    assert np.abs(saved - farm).max() <= 1.5 / 255


GUI_SCRIPT = REPO / "tests" / "blender_scripts" / "slim_render_geometry_gui.py"


@pytest.mark.blender_binary
def test_the_ui_keeps_render_meshes_current_and_f12_renders_them(run_blender_gui):
    run = run_blender_gui(GUI_SCRIPT, timeout=300).check()
    report = run.json()
    print("render_pre on the main thread in the UI:", report["render_pre_main_thread"],
          f"keeper {report['keeper_seconds']:.1f} s")
    assert report["keeper_after_import"] and report["stale_after_change"] and report["keeper_after_change"]
    assert report["f12"] == ["RUNNING_MODAL"] and len(report["render_pre_main_thread"]) == 1  # the handler ran
    # Measured, not assumed: in the UI the render job calls render_pre off the main
    # thread, which is why render_geometry.py keeps meshes current with the keeper.
    assert report["render_pre_main_thread"] == [False]
    from slim_addon.core.formats.image import read_png

    centre = read_png(report["render_path"])[28:36, 28:36, :3].astype(float)  # 64x64, the sphere fills the middle
    assert (centre[..., 0] > 2.5 * centre[..., 1]).all(), centre.mean((0, 1))
