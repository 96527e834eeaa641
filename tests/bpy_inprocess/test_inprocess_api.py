"""The operators and the scripting API cannot drift: on the same input, Fit
SLIM Surface gives api.fit_object's model, Convert to Mesh gives
api.to_mesh's mesh, Render Preview writes api.render_scene's image (bpy
5.0.1 in process). Operator float properties are float32, so the options
here are powers of two, the same number on both sides."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import FIELDS, import_sample, make_active, model_diff  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_addon.core.formats.image import read_png, write_png  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

TORUS = str(REPO / "sample_models" / "torus.slim")


def test_fit_operator_gives_the_api_model(empty_file):
    bpy.ops.mesh.primitive_torus_add(major_segments=32, minor_segments=12)
    source = bpy.context.view_layer.objects.active
    source.location, source.scale = (1.0, 2.0, 0.5), (1.5, 1.5, 1.5)  # object space: the transform is not fitted
    bpy.context.view_layer.update()
    expected = api.fit_object(bpy.context, source, tolerance=2 ** -8, max_degree=2)
    result = bpy.ops.object.slim_fit('EXEC_DEFAULT', tolerance=2 ** -8, max_degree='2')
    assert result == {'FINISHED'}
    fitted = bpy.data.objects[f"{source.name}_slim"]
    model = api.model_of(fitted)
    assert model.node_count == expected.node_count > 20
    assert [f for f in model_diff(model, expected) if f in FIELDS] == []  # metadata has timings
    assert np.array_equal(np.array(fitted.matrix_world), np.array(source.matrix_world))


def test_to_mesh_operator_gives_the_api_mesh(empty_file):
    obj = import_sample(TORUS)
    expected = api.to_mesh(api.model_of(obj), resolution=2 ** -6)
    assert bpy.ops.object.slim_to_mesh('EXEC_DEFAULT', resolution=2 ** -6) == {'FINISHED'}
    mesh = bpy.data.objects["torus_mesh"].data
    vertices = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", vertices)
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    assert len(mesh.polygons) == len(expected.faces) > 1000
    assert np.array_equal(vertices.reshape(-1, 3), expected.vertices.astype(np.float32))
    assert np.array_equal(loops.reshape(-1, 3), expected.faces)
    corner = np.empty(3 * len(mesh.loops), dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", corner)
    cosine = np.einsum("ij,ij->i", corner.reshape(-1, 3), expected.normals[loops])
    assert cosine.min() > 0.9999  # custom normals are stored at reduced precision


def test_render_preview_writes_the_api_image(empty_file, tmp_path):
    obj = import_sample(TORUS)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    bpy.context.collection.objects.link(camera)
    camera.location, camera.rotation_euler = (0.0, -4.0, 2.5), (1.0, 0.0, 0.0)
    scene = bpy.context.scene
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 48, 100
    make_active(obj)
    assert bpy.ops.slim.render_preview(filepath=str(tmp_path / "op.png")) == {'FINISHED'}
    image, stats = api.render_scene(bpy.context)
    write_png(tmp_path / "api.png", image)
    assert [o.name for o, _ in stats] == ["torus"] and stats[0][1].drawn_nodes > 0
    written = read_png(tmp_path / "op.png")
    assert written.shape[:2] == (48, 64) and (written[..., 3] > 0).sum() > 200
    assert np.array_equal(written, read_png(tmp_path / "api.png"))
