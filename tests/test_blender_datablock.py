"""The SLIM data block (slim_addon/blender/datablock.py) in real Blender:
import, save and reload, undo and redo, duplicate linked and full, append
and link, transforms and parenting, all bit for bit; Apply Transform; corrupt blocks are
refused with a message naming the problem; `obj.slim.node_count`.

Runs slim_datablock.py in fresh processes from the installed extension zip
on bpy 5.0.1 and 4.2 LTS. From the repository, the same checks run in
process: tests/bpy_inprocess/test_inprocess_datablock.py."""

import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_datablock.py"
SAMPLES = ("torus", "torus_t", "sphere")


def check_report(r, version_prefix):
    assert r["blender"].startswith(version_prefix)
    assert r["imported"] == {name: [] for name in SAMPLES}
    assert r["node_count"] == {"torus": 1017, "torus_t": 1017, "sphere": 421}
    assert r["plain_node_count"] == [0, 0]
    assert r["node_count_writable"] is False
    assert r["display_type"] == "BOUNDS"  # no render rows yet (-b: no keeper)
    # float32 vertex positions, so the box matches to float32 rounding.
    assert r["bounds_error"] < 1e-6
    assert r["transformed"] == []

    similarity = r["apply_transform"]["similarity"]
    assert similarity["identity_matrix"] and similarity["in_step"]
    # Blender applies the map to float32 vertices: the baked arrays match the
    # transformed model to float32 precision, each node's function too.
    assert similarity["center_error"] < 1e-5 and similarity["function_error"] < 1e-5
    assert similarity["radius_ratio"] == pytest.approx(1.5, rel=1e-5)
    non_uniform = r["apply_transform"]["non_uniform"]
    assert non_uniform["identity_matrix"] and non_uniform["in_step"]
    assert non_uniform["center_error"] < 1e-5 and non_uniform["function_error"] < 1e-5
    assert non_uniform["radius_ratio"] == pytest.approx(max(non_uniform["sigma"]), rel=1e-5)
    single = r["apply_transform"]["single_vertex"]
    assert single["arrays"] == [] and "edited" in single["error"]

    assert r["reloaded"] == {name: [] for name in SAMPLES}
    assert r["reloaded_node_count"] == 1017
    assert r["reloaded_parent"] == "parent"
    assert r["reloaded_scale"] == pytest.approx([1.0, 2.5, 0.5])

    assert r["undo_names"] == [["torus"], ["torus"], [], ["torus"]]
    assert r["undo_location"] == [0.0, 0.0, 0.0]
    assert r["undo_meshes_after_full_undo"] == 0
    assert r["redo"] == []
    assert r["redo_location"] == [3.0, 0.0, 0.0]

    assert r["duplicate_linked_shares_mesh"] and r["duplicate_full_own_mesh"]
    assert r["duplicate_linked"] == [] and r["duplicate_full"] == []
    assert r["duplicate_display"] == ["BOUNDS", "BOUNDS"]

    assert r["appended"] == {"torus": [], "sphere": []}
    assert r["appended_library"] == [True, True]
    assert r["linked"] == [] and r["linked_library"] and r["linked_node_count"] == 1017

    corrupt = r["corrupt"]
    assert "423" in corrupt["deleted_vertex"] and "edited" in corrupt["deleted_vertex"]
    assert "node 7" in corrupt["nan_radius"] and "radii" in corrupt["nan_radius"]
    assert "parents" in corrupt["bad_parent"] and "out of range" in corrupt["bad_parent"]
    assert "slim_k05" in corrupt["missing_attribute"]
    assert "slim_node_count" in corrupt["bad_count"]
    assert "slim_metadata" in corrupt["bad_metadata"]
    assert "node 2" in corrupt["bad_degree"] and "degrees" in corrupt["bad_degree"]
    assert all(message.startswith("SLIM data of mesh ") for message in corrupt.values())
    assert "not a SLIM surface" in r["not_slim"]


def test_datablock_from_installed_extension(bpy_venv, run_bpy, extension_zip):
    run = run_bpy(SCRIPT, f"zip:{extension_zip}", venv=bpy_venv).check()
    report = run.json()
    assert report["package"] == "bl_ext.user_default.slim_surfaces.slim_addon"
    check_report(report, blender_runner.bpy_version_prefix(bpy_venv))
    # AddonPreferences registered under the extension's own module name.
    assert report["preferences"] == [pytest.approx(0.001), "studio"]
