"""Import/export operators in real Blender (bpy 5.0.1 and 4.2 LTS): several
files at once as one undo step; every failed import is CANCELLED with a
message naming the file and the problem and leaves bpy.data as it was;
export in model coordinates is bit for bit; export in world coordinates is
the transformed model (every node's function checked at sample points);
non-uniform scale is refused or enclosed on request; writes are atomic."""

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_io.py"


@pytest.fixture(scope="module", params=blender_runner.bpy_lane_params())
def report(request, tmp_path_factory):
    """One run of the script per bpy version, shared by this module's tests."""
    out = tmp_path_factory.mktemp(f"io_{request.param}")
    return blender_runner.bpy_report(request.param, SCRIPT, out, "repo")


def test_import_several_files_as_one_undo_step(report):
    assert report["multi_result"] == ["FINISHED"]
    assert report["multi_objects"] == ["planes", "sphere", "torus"]
    assert report["multi_selected"] == ["planes", "sphere", "torus"]
    assert report["multi_node_counts"] == [255, 421, 1017]
    assert report["multi_after_one_undo"] == []


@pytest.mark.parametrize("case, words", [
    ("missing", ["nope.slim", "No such file"]),
    ("truncated", ["truncated.slim", "truncated"]),
    ("garbage", ["garbage.slim2t", "degree"]),
    ("wrong_extension", ["model.txt", "extension"]),
    ("directory", ["files", "extension"]),
    ("good_and_bad", ["truncated.slim"]),
    ("mixed", ["missing.slim"]),  # torus.slim was fine, but nothing is imported
])
def test_failed_import_changes_nothing(report, case, words):
    failure = report["failures"][case]
    assert failure["result"] == ["CANCELLED"]
    assert failure["counts_unchanged"] and failure["names_unchanged"]
    assert failure["message"].startswith("Error: Cannot import: ")
    for word in words:
        assert word in failure["message"]


def test_export_in_model_coordinates(report):
    assert report["export_model_result"] == ["FINISHED"]
    assert report["export_model"] == []  # bit for bit, whatever the object's transform
    assert report["export_slim2t_result"] == ["FINISHED"]
    assert report["export_slim2t_same_centers"]
    assert report["export_slim2t_coeff_rel"] <= 1e-6
    assert report["export_ext_result"] == ["FINISHED"] and report["export_ext_written"]


@pytest.mark.parametrize("case, scale", [("similarity", 3.0), ("mirror", 3.0), ("translation", 1.0)])
def test_export_in_world_coordinates_is_the_transformed_model(report, case, scale):
    world = report["world"][case]
    assert world["result"] == ["FINISHED"]
    assert world["function_error"] < 1e-12
    assert world["center_error"] < 1e-9
    assert world["radius_ratio"] == pytest.approx([scale, scale], rel=1e-6)
    assert world["degrees_same"] and world["parents_same"]


def test_far_slim2t_export_warns_about_float32_centres(report):
    assert report["far_slim2t_result"] == ["FINISHED"] and report["far_slim2t_written"]
    output = report["far_slim2t_output"]
    assert "float32" in output and "support radii" in output and "keep .slim" in output, output


def test_non_uniform_scale_is_refused_or_enclosed(report):
    refused = report["world"]["non_uniform_refused"]
    assert refused["result"] == ["CANCELLED"] and not refused["written"]
    assert "non-uniform scale" in refused["message"] and "Enclose Supports" in refused["message"]
    enclose = report["world"]["non_uniform_enclose"]
    assert enclose["result"] == ["FINISHED"]
    assert enclose["function_error"] < 1e-12  # each node's function is exact ...
    largest = max(enclose["sigma"])  # ... inside a support grown by the largest axis scale
    assert enclose["radius_ratio"] == pytest.approx([largest, largest], rel=1e-9)
    zero = report["world"]["zero_scale"]
    assert zero["result"] == ["CANCELLED"] and "zero scale" in zero["message"] and not zero["written"]


def test_failed_export_leaves_files_alone(report):
    corrupt = report["export_corrupt"]
    assert corrupt["result"] == ["CANCELLED"] and corrupt["file_unchanged"]
    assert "slim_radius" in corrupt["message"]
    bad_folder = report["export_bad_folder"]
    assert bad_folder["result"] == ["CANCELLED"] and "does not exist" in bad_folder["message"]
    assert report["temp_files_left"] == []
    assert report["export_poll_plain"] is False


def test_drag_and_drop_and_menus(report):
    handler = report["file_handler"]
    assert handler["is_file_handler"]
    assert handler["operator"] == "import_scene.slim"
    assert handler["extensions"] == ".slim;.slim2t"
    assert handler["poll_drop_without_3d_view"] is False
    assert report["menus"] == [True, True, True]
