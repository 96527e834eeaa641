"""The operators' polls and their reports on bad input, in process (bpy
5.0.1): every refusal is CANCELLED with a message naming the object or file
and the problem, and leaves bpy.data as it was. The full operator runs
(fit, convert, import and export, render preview) stay in
tests/test_blender_*.py, on bpy 5.0.1, 4.2 LTS and the 4.3 binary."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import data_counts, import_sample, make_active, model_diff, operator_call  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

SAMPLE_DIR = REPO / "sample_models"
TORUS = str(SAMPLE_DIR / "torus.slim")


def _mesh_object(name, points):
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", np.asarray(points, dtype=np.float32).ravel())
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.collection.objects.link(obj)
    make_active(obj)
    return obj


def _unchanged(call):
    """call()'s (result, message) and whether bpy.data kept its counts and names."""
    before = data_counts(), sorted(o.name for o in bpy.data.objects)
    result, message = call()
    return result, message, (data_counts(), sorted(o.name for o in bpy.data.objects)) == before


# ------------------------------------------------------------------ polls
def test_fit_polls_for_a_mesh_or_point_cloud_in_object_mode(empty_file):
    assert not bpy.ops.object.slim_fit.poll()  # nothing active
    make_active(import_sample(TORUS))
    assert not bpy.ops.object.slim_fit.poll()  # already a SLIM surface
    _mesh_object("plain", [(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    assert bpy.ops.object.slim_fit.poll()


def test_to_mesh_and_export_poll_for_a_slim_object(empty_file):
    _mesh_object("plain", [(0, 0, 0)])
    assert not bpy.ops.object.slim_to_mesh.poll()
    assert not bpy.ops.export_scene.slim.poll()
    import_sample(TORUS)
    assert bpy.ops.object.slim_to_mesh.poll() and bpy.ops.export_scene.slim.poll()


# ------------------------------------------------------------------- fit
@pytest.mark.parametrize("points, words", [
    ([], ["Cannot fit 'bad'", "no vertices"]),
    ([(0, 0, 0), (1, 0, 0)], ["Cannot fit 'bad'", "at least 3"]),
], ids=["empty", "two_points"])
def test_fit_reports_bad_input_and_creates_nothing(empty_file, points, words):
    _mesh_object("bad", points)
    result, message, unchanged = _unchanged(lambda: operator_call(bpy.ops.object.slim_fit, 'EXEC_DEFAULT'))
    assert result == {"CANCELLED"} and unchanged
    for word in words:
        assert word in message


# --------------------------------------------------------------- to mesh
def test_to_mesh_reports_a_corrupt_block_and_creates_nothing(empty_file):
    obj = import_sample(str(SAMPLE_DIR / "sphere.slim"))
    obj.data.attributes.remove(obj.data.attributes["slim_k05"])
    result, message, unchanged = _unchanged(lambda: operator_call(bpy.ops.object.slim_to_mesh, 'EXEC_DEFAULT'))
    assert result == {"CANCELLED"} and unchanged
    assert "Cannot convert 'sphere'" in message and "slim_k05" in message


# ---------------------------------------------------------------- import
@pytest.fixture
def bad_files(tmp_path):
    blob = (SAMPLE_DIR / "torus.slim").read_bytes()
    (tmp_path / "truncated.slim").write_bytes(blob[: len(blob) // 2])
    (tmp_path / "garbage.slim2t").write_bytes(np.random.default_rng(0).bytes(999))
    shutil.copy(SAMPLE_DIR / "torus.slim", tmp_path / "model.txt")
    return tmp_path


IMPORT_FAILURES = {
    "missing": (lambda d: dict(filepath=str(d / "nope.slim")), ["nope.slim", "No such file"]),
    "truncated": (lambda d: dict(filepath=str(d / "truncated.slim")), ["truncated.slim", "truncated"]),
    "garbage": (lambda d: dict(filepath=str(d / "garbage.slim2t")), ["garbage.slim2t"]),
    "wrong_extension": (lambda d: dict(filepath=str(d / "model.txt")), ["model.txt", "extension"]),
    "directory": (lambda d: dict(filepath=str(d)), ["extension"]),
    "mixed": (lambda d: dict(directory=str(SAMPLE_DIR) + os.sep,
                             files=[{"name": "torus.slim"}, {"name": "missing.slim"}]), ["missing.slim"]),
}


@pytest.mark.parametrize("case", sorted(IMPORT_FAILURES))
def test_failed_import_changes_nothing(empty_file, bad_files, case):
    import_sample(str(SAMPLE_DIR / "sphere.slim"))  # something already in the scene
    arguments, words = IMPORT_FAILURES[case]
    result, message, unchanged = _unchanged(
        lambda: operator_call(bpy.ops.import_scene.slim, 'EXEC_DEFAULT', True, **arguments(bad_files)))
    assert result == {"CANCELLED"} and unchanged
    assert message.startswith("Error: Cannot import: ")
    for word in words:
        assert word in message


# ---------------------------------------------------------------- export
def test_failed_export_leaves_the_file_alone(empty_file, tmp_path):
    target = tmp_path / "kept.slim"
    shutil.copy(TORUS, target)
    broken = import_sample(TORUS)
    broken.data.attributes.remove(broken.data.attributes["slim_radius"])
    result, message = operator_call(bpy.ops.export_scene.slim, filepath=str(target))
    assert result == {"CANCELLED"} and "slim_radius" in message
    assert target.read_bytes() == (SAMPLE_DIR / "torus.slim").read_bytes()
    import_sample(TORUS)
    result, message = operator_call(bpy.ops.export_scene.slim, filepath=str(tmp_path / "no" / "dir.slim"))
    assert result == {"CANCELLED"} and "does not exist" in message
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.slim"]  # no temporary file left


def test_export_then_import_is_bit_for_bit(empty_file, tmp_path):
    obj = import_sample(TORUS)
    obj.location = (1.0, 2.0, 3.0)  # model coordinates: the transform is not applied
    assert operator_call(bpy.ops.export_scene.slim, filepath=str(tmp_path / "out.slim"))[0] == {"FINISHED"}
    assert model_diff(api.load(tmp_path / "out.slim"), api.load(TORUS)) == []



def test_slim2t_export_of_cubics_is_refused_or_reduced(empty_file, tmp_path):
    """.slim2t holds quadrics only: cubic nodes are refused with the way out
    named, and Reduce Cubics writes the best quadrics api.reduce_cubics gives."""
    from slim_verify import fuzz_cases

    cubic = fuzz_cases.small_model()
    assert (cubic.degrees == 3).any()
    api.save(cubic, tmp_path / "cubic.slim")
    import_sample(str(tmp_path / "cubic.slim"))
    target = tmp_path / "out.slim2t"
    result, message = operator_call(bpy.ops.export_scene.slim, filepath=str(target), file_format='SLIM2T')
    assert result == {"CANCELLED"} and "Reduce Cubics" in message and not target.exists()
    result, _ = operator_call(bpy.ops.export_scene.slim, filepath=str(target), file_format='SLIM2T',
                              reduce_cubics=True)
    assert result == {"FINISHED"}
    written = api.load(target)
    assert (written.degrees <= 2).all()
    np.testing.assert_allclose(written.coeffs, api.reduce_cubics(cubic)[0].coeffs, atol=1e-6)

# -------------------------------------------------------- render preview
def test_render_preview_without_a_camera_is_refused(empty_file, tmp_path):
    import_sample(TORUS)
    result, message = operator_call(bpy.ops.slim.render_preview, filepath=str(tmp_path / "x.png"))
    assert result == {"CANCELLED"} and "no camera" in message
    assert not (tmp_path / "x.png").exists()
