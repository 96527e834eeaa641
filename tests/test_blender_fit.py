"""Object > Fit SLIM Surface (object.slim_fit) in background Blender (bpy
5.0.1 and 4.2 LTS): a new SLIM object on the source's transform matching
the mesh, one undo step, the worker-thread job's progress and
cancellation, bad input reported with nothing created. The modal path (a
timer, Esc) runs in the real UI in tests/test_blender_gui.py."""

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_fit.py"


@pytest.fixture(scope="module", params=blender_runner.bpy_lane_params())
def report(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"fit_{request.param}")
    return blender_runner.bpy_report(request.param, SCRIPT, out, "repo")


def test_fit_makes_a_slim_object_on_the_mesh(report):
    fit = report["fit"]
    assert fit["result"] == ["FINISHED"]
    assert fit["name"] == "Torus_slim" and fit["new_objects"] == 1
    assert fit["node_count"] > 20 and fit["max_degree"] <= 2
    assert fit["display_type"] == "BOUNDS"  # until the keeper makes render rows
    assert fit["same_matrix"] and fit["source_hidden"]
    # The rendered SLIM surface lies on the source triangles (a faceted
    # torus, so allow a few times the tolerance of 0.002 x the diagonal).
    assert fit["mask_iou"] > 0.98
    assert fit["depth_error_p99"] < 3 * 0.002 * fit["diagonal"]


def test_fit_is_one_undo_step(report):
    assert report["undo"] == {"objects": ["Torus"], "source_hidden": False}


def test_worker_job_progress_and_cancel(report):
    cancel = report["cancel"]
    assert cancel["done"] and cancel["error"] == "SlimCancelled" and cancel["model"]
    assert cancel["progress_calls"] >= 3 and cancel["fractions_in_range"]
    thread_fit = report["thread_fit"]
    assert thread_fit["done"] and thread_fit["error"] == "None"
    assert thread_fit["nodes"] > 0 and thread_fit["final_fraction"] == 1.0


def test_bad_input_is_reported(report):
    assert report["empty"]["result"] == ["CANCELLED"] and report["empty"]["unchanged"]
    assert "no vertices" in report["empty"]["message"]
    assert report["two_points"]["result"] == ["CANCELLED"] and report["two_points"]["unchanged"]
    assert "at least 3" in report["two_points"]["message"]
    assert report["poll_on_slim"] is False
