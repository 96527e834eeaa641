"""The viewport drawing code and `slim.render_preview` on the GPU (Mesa
llvmpipe here), on bpy 5.0.1, bpy 4.2 LTS and the Blender 4.3 binary in
background mode. Draw handlers never fire without a UI, so the script calls
the handler's drawing function with its own matrices and framebuffer
(tests/test_blender_gui.py covers the real viewport)."""

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_viewport.py"
PROJECTIONS = ("perspective", "orthographic")


@pytest.fixture(scope="module", params=blender_runner.lane_params(binaries=True, backends=True))
def report(request, tmp_path_factory):
    """One run of the script per Blender lane, shared by this module's tests."""
    out = tmp_path_factory.mktemp("viewport")
    return blender_runner.lane_report(request.param, SCRIPT, "repo", out_dir=out)


def test_nothing_happens_without_slim_objects(report):
    # The draw path returned before creating the renderer: no GPU work, no allocation.
    assert report["no_slim"] == {"stats": 0, "renderer_created": False, "drawn_pixels": 0, "refs": []}
    assert report["all_hidden"] == {"stats": 0, "renderer_created": False, "drawn_pixels": 0}


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_composite_with_depth_against_a_prefilled_depth_buffer(report, projection):
    c = report["composite"][projection]
    assert c["drawn_nodes"] > 0
    # A tilted plane cuts through the torus: both sides of the test happen.
    assert c["slim_front_fraction"] > 0.1 and c["plane_front_of_slim_fraction"] > 0.03
    assert c["slim_front_color_error"] < 1e-5  # the surface where it is in front ...
    assert c["plane_front_is_red"]  # ... the plane where the plane is in front,
    assert c["depth_error"] < 1e-5  # and the depth buffer holds the nearer of the two.
    assert c["untouched_outside"]


def test_several_objects_occlude_each_other_in_any_order(report):
    order = report["order"]
    assert order["max_difference"] == 0.0 and order["depth_difference"] == 0.0
    assert order["torus_pixels_shown"] > 500 and order["sphere_pixels_shown"] > 200
    assert order["union_is_covered"]


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_object_transform_matches_the_cpu_reference(report, projection):
    # Parent rotation, location, rotation and uniform scale, drawn from the
    # object's matrix_world, against the float64 ray caster on the model
    # exported in world coordinates.
    t = report["transform"][projection]
    assert t["pixels"] > 1000
    assert t["iou"] >= 0.995
    assert t["depth_p99"] < 1e-5


def test_visibility(report):
    # Hidden, disabled in viewports and in an excluded collection: not drawn.
    assert report["visible"] == ["torus"]


def test_gpu_caches(report):
    # First draw uploads; a redraw does not; a linked duplicate shares the
    # upload; new data (a new data version) uploads again.
    assert report["uploads"] == [1, 1, 1, 2]
    assert report["script_edit_uploads"] == 1  # arrays edited by a script: read again
    assert report["linked_objects_drawn"] == 2
    outside = report["outside"]
    assert outside["culled"] == [True, True] and outside["drawn"] == [0, 0]
    assert outside["uploads"] == 0 and outside["drawn_pixels"] == 0
    assert report["freed_on_delete"] == {"models": False, "renderer": False}
    assert report["undo"]["cached_after_undo"] == 0
    assert report["undo"]["uploads"] == 1 and report["undo"]["drawn_pixels"] > 1000


def test_corrupt_block_draws_nothing_and_reports(report):
    corrupt = report["corrupt"]
    assert corrupt["drawn_pixels"] == 0
    [(error, drawn)] = corrupt["stats"]
    assert "slim_k03" in error and drawn == 0
    assert corrupt["panel_error"] == error


def test_support_spheres_and_stats(report):
    assert report["support_spheres_changed_pixels"] > 100
    stats = report["stats"]
    assert stats["nodes"] == 1017 and 0 < stats["drawn_nodes"] <= 1017
    assert stats["frames"] >= 1 and stats["ms"] > 0


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_render_preview_writes_the_camera_view(report, projection):
    p = report["preview"][projection]
    assert p["result"] == ["FINISHED"] and p["written"]
    assert p["shape"] == [90, 120, 4]
    assert p["pixels"] > 1000
    assert p["iou"] >= 0.99  # against the CPU reference from the same camera
    assert p["shaded_levels"] > 50  # shaded, not flat


def test_render_preview_errors(report):
    preview = report["preview"]
    assert preview["no_camera"]["result"] == ["CANCELLED"] and "no camera" in preview["no_camera"]["message"]
    assert preview["bad_folder"]["result"] == ["CANCELLED"] and "No such file" in preview["bad_folder"]["message"]
    assert preview["hide_render_pixels"] == 0
