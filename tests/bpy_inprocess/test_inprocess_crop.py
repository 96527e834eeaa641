"""Crop SLIM (blender/operators_crop.py) in process, bpy 5.0.1: a cube's
bounds, a closed mesh and the 3D cursor's box as regions, in the SLIM
object's own space; one undo step; the refusals report and change nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import data_counts, import_sample, operator_call  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_addon.blender import datablock  # noqa: E402
from slim_addon.core.model.crop import BoxRegion, crop  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

TORUS = str(REPO / "sample_models" / "torus.slim")


@pytest.fixture
def scene(empty_file):
    """A torus (scaled, moved) and a cube beside it; the torus active, both selected."""
    torus = import_sample(TORUS)
    torus.location = (0.5, 0.0, 0.0)
    torus.scale = (2.0, 2.0, 2.0)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(2.5, 0.0, 0.0))
    cube = bpy.context.active_object
    cube.scale = (1.0, 2.0, 1.0)
    cube.rotation_euler = (0.0, 0.0, 0.3)
    bpy.context.view_layer.update()
    select(torus, cube)
    return torus, cube


def select(active, *others):
    for obj in bpy.context.selected_objects:
        obj.select_set(False)
    for obj in (active, *others):
        obj.select_set(True)
    bpy.context.view_layer.objects.active = active


def model_space(torus, world_matrix):
    return np.linalg.inv(np.array(torus.matrix_world)) @ world_matrix


def cube_box(cube):
    return np.array(cube.matrix_world) @ np.diag([0.5, 0.5, 0.5, 1.0])  # the 1 m cube's bounds


def test_crop_to_a_cube_bounds_in_model_space(scene):
    torus, cube = scene
    before = api.model_of(torus)
    version = datablock.data_version(torus.data)
    result, message = operator_call(bpy.ops.object.slim_crop, region='BOUNDS', mode='KEEP')
    assert result == {'FINISHED'}, message
    after = api.model_of(torus).validate()
    want, report = crop(before, BoxRegion(model_space(torus, cube_box(cube))))
    assert 0 < after.node_count == report.nodes_after < before.node_count
    assert np.array_equal(after.centers, want.centers) and np.array_equal(after.parents, want.parents)
    assert datablock.data_version(torus.data) == version + 1  # caches see new content
    assert torus.slim.node_count == after.node_count
    assert after.metadata["crop"][-1]["mode"] == "keep"


def test_remove_mode_and_a_mesh_region(scene):
    torus, cube = scene
    before = api.model_of(torus)
    assert operator_call(bpy.ops.object.slim_crop, region='MESH', mode='REMOVE')[0] == {'FINISHED'}
    removed = api.model_of(torus)
    keep, _ = crop(before, BoxRegion(model_space(torus, cube_box(cube))))
    assert removed.is_leaf.sum() + keep.is_leaf.sum() == before.is_leaf.sum()
    assert removed.metadata["crop"][-1]["region"]["type"] == "mesh"


def test_cursor_box(scene):
    torus, _cube = scene
    select(torus)
    cursor = bpy.context.scene.cursor
    cursor.location = (-1.5, 0.0, 0.0)
    cursor.rotation_euler = (0.0, 0.0, math.radians(30))
    bpy.context.view_layer.update()
    before = api.model_of(torus)
    assert operator_call(bpy.ops.object.slim_crop, region='CURSOR', size=(1.0, 3.0, 2.0))[0] == {'FINISHED'}
    world = np.array(cursor.matrix) @ np.diag([0.5, 1.5, 1.0, 1.0])
    want, _ = crop(before, BoxRegion(model_space(torus, world)))
    assert np.array_equal(api.model_of(torus).centers, want.centers)


def test_one_undo_step_restores_the_nodes(scene):
    name = scene[0].name  # undo replaces the Python objects: look up by name
    count = scene[0].slim.node_count
    bpy.ops.ed.undo_push(message="scene ready")
    # 'EXEC_DEFAULT', True: undo as the UI calls it (a script's call pushes no step)
    assert operator_call(bpy.ops.object.slim_crop, 'EXEC_DEFAULT', True, region='BOUNDS')[0] == {'FINISHED'}
    cropped = bpy.data.objects[name].slim.node_count
    assert cropped < count
    bpy.ops.ed.undo()  # the crop's own step: back to "scene ready", not before it
    torus = bpy.data.objects[name]
    assert torus.slim.node_count == count and "Cube" in bpy.data.objects
    assert api.model_of(torus).node_count == count
    bpy.ops.ed.redo()
    assert bpy.data.objects[name].slim.node_count == cropped


def _refused(words, **kwargs):
    before = data_counts()
    torus = bpy.data.objects["torus"]
    model = api.model_of(torus)
    result, message = operator_call(bpy.ops.object.slim_crop, **kwargs)
    assert result == {'CANCELLED'} and words in message, message
    assert data_counts() == before
    assert api.model_of(torus).node_count == model.node_count


def test_refusals(scene):
    torus, cube = scene
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(2.0, 0.0, 0.0))
    plane = bpy.context.active_object
    select(torus)
    _refused("select a region object", region='BOUNDS')
    select(torus, cube, plane)
    _refused("not 2", region='BOUNDS')
    select(torus, plane)
    _refused("not closed", region='MESH')
    _refused("flat", region='BOUNDS')
    cube.location = (50.0, 0.0, 0.0)
    select(torus, cube)
    bpy.context.view_layer.update()
    _refused("nothing would be left", region='BOUNDS')
    cube.location = (0.0, 0.0, 0.0)
    cube.scale = (30.0, 30.0, 30.0)
    bpy.context.view_layer.update()
    _refused("nothing would be left", region='BOUNDS', mode='REMOVE')
    select(cube)
    assert not bpy.ops.object.slim_crop.poll()  # no SLIM surface active
    select(torus)
    cube.scale = (1.0, 1.0, 1.0)
    torus.scale = (2.0, 0.0, 2.0)  # a flattened SLIM object has no model space to crop in
    bpy.context.view_layer.update()
    _refused("zero scale", region='CURSOR')
