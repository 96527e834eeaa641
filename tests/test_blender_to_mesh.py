"""Object > SLIM > Convert to Mesh (object.slim_to_mesh) in background
Blender (bpy 5.0.1, 4.2 LTS and the Blender 4.3 binary `-b`): a watertight triangle mesh on the SLIM
surface beside the kept SLIM object, smooth with custom normals from the
gradient, one undo step, the worker job's progress and cancellation, a
corrupt block reported with nothing created; and the modal path (worker
thread, cancel) in the Blender 4.3 GUI."""

import numpy as np
import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO
from slim_addon.core.mesh.field import SlimField
from slim_addon.core.formats.model_io import load_model
from slim_addon.core.mesh.polygonize import zero_set_distance

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_to_mesh.py"
GUI_SCRIPT = REPO / "tests" / "blender_scripts" / "slim_to_mesh_gui.py"
TORUS = REPO / "sample_models" / "torus.slim"


@pytest.fixture(scope="module", params=blender_runner.lane_params(binaries=True))
def run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("to_mesh")
    r = blender_runner.lane_report(request.param, SCRIPT, "repo", out_dir=out)
    return r, np.load(out / "mesh.npz")


def test_convert_makes_a_watertight_mesh_beside_the_slim_object(run):
    report, _ = run
    c = report["convert"]
    assert c["result"] == ["FINISHED"], c["message"]
    assert c["name"] == "torus_mesh" and c["type"] == "MESH" and c["new_objects"] == 1
    assert c["faces"] > 1000 and c["triangles_only"]
    assert c["edges_in_two_faces"]  # watertight and manifold: every edge in exactly two faces
    assert c["vertices"] - c["edges"] + c["faces"] == 0  # a torus
    assert c["same_matrix"] and c["slim_kept"]
    assert c["active_is_mesh"] and not c["source_selected"]


def test_vertices_lie_on_the_slim_surface(run):
    report, arrays = run
    field = SlimField(load_model(TORUS))
    distance = zero_set_distance(field, arrays["vertices"].astype(np.float64))
    assert len(distance) == report["convert"]["vertices"]
    # float32 positions in Blender: ~1e-7 of the unit-sized torus
    assert np.all(np.isfinite(distance)) and distance.max() < 1e-5, distance.max()


def test_smooth_shading_and_custom_normals_from_the_gradient(run):
    report, arrays = run
    assert report["convert"]["all_smooth"] and report["convert"]["has_custom_normals"]
    field = SlimField(load_model(TORUS))
    points = arrays["vertices"].astype(np.float64)[arrays["loop_vertex"]]
    gradient = field.evaluate(points, with_gradient=True).gradient
    expected = gradient / np.linalg.norm(gradient, axis=1, keepdims=True)
    cosine = np.einsum("ij,ij->i", expected, arrays["corner_normals"].astype(np.float64))
    assert cosine.min() > 0.9999, cosine.min()


def test_convert_is_one_undo_step(run):
    report, _ = run
    assert report["undo"] == {"objects": ["torus"], "counts_restored": True}
    assert report["adaptive"]["result"] == ["FINISHED"] and report["adaptive"]["faces"] > 100


def test_worker_job_progress_and_cancel(run):
    report, _ = run
    cancel = report["cancel"]
    assert cancel["done"] and cancel["error"] == "SlimCancelled" and cancel["no_mesh"]
    assert cancel["progress_calls"] >= 3 and cancel["fractions_in_range"]
    job = report["thread_job"]
    assert job["done"] and job["error"] == "None" and job["faces"] > 0 and job["final_fraction"] == 1.0


def test_corrupt_block_is_reported_and_nothing_changes(run):
    report, _ = run
    corrupt = report["corrupt"]
    assert corrupt["result"] == ["CANCELLED"] and corrupt["unchanged"]
    assert "Cannot convert 'sphere'" in corrupt["message"] and "slim_k05" in corrupt["message"]
    assert report["poll_on_plain_mesh"] is False


@pytest.mark.blender_binary
def test_convert_runs_modally_in_the_ui_and_cancels(run_blender_gui):
    report = run_blender_gui(GUI_SCRIPT, timeout=180).check().json()
    modal = report["modal"]
    assert modal["started"] == ["RUNNING_MODAL"] and "OBJECT_OT_slim_to_mesh" in modal["modal_operators"]
    assert modal["faces"] > 1000
    cancel = report["cancel"]
    assert cancel["started"] == ["RUNNING_MODAL"] and cancel["job_reachable"] and cancel["stopped"]
    assert cancel["error"] == "SlimCancelled" and cancel["new_objects"] == 0
