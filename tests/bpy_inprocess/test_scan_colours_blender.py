"""Scan colours in Blender (issue 15), in process, bpy 5.0.1: a coloured
.slim imports with its node colours in the data block (exact float64
attributes slim_cr/cg/cb), they survive saving and reloading the .blend
(render geometry written by save_pre included), and Update Render Geometry
writes the render mesh's blended colours to `slim_color`, the active and
render colour attribute, red on one side and blue on the other, which a
Workbench F12 in Attribute colour mode shows; a model without colours gets
none of these attributes."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import import_sample, make_active, model_diff, operator_call  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_addon.blender import datablock, render_geometry  # noqa: E402
from slim_addon.core.errors import SlimFormatError  # noqa: E402
from slim_addon.core.fit.pipeline import fit_points  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

RES = 0.05


@pytest.fixture(scope="module")
def coloured_file(tmp_path_factory):
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0, 2 * np.pi, 6000)
    p = np.stack([(1 + 0.35 * np.cos(v)) * np.cos(u), (1 + 0.35 * np.cos(v)) * np.sin(u), 0.35 * np.sin(v)], 1)
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    model = fit_points(p, nrm, colors=np.where(p[:, :1] < 0, [[1.0, 0, 0]], [[0, 0, 1.0]]))
    path = tmp_path_factory.mktemp("colours") / "torus_rb.slim"
    api.save(model, path)
    return path, api.load(path)  # what the file holds (units added to the metadata)


@pytest.fixture
def obj(empty_file, coloured_file):
    o = import_sample(str(coloured_file[0]))
    o.slim.render_resolution = RES
    return o


def display_colours(mesh) -> np.ndarray:
    attr = mesh.attributes[datablock.RENDER_COLOR_ATTR]
    assert attr.data_type == 'FLOAT_COLOR' and attr.domain == 'POINT'
    rgba = np.empty(4 * len(mesh.vertices), dtype=np.float32)
    attr.data.foreach_get("color", rgba)
    return rgba.reshape(-1, 4)


def positions(mesh) -> np.ndarray:
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_import_carries_the_node_colours_bit_for_bit(obj, coloured_file):
    truth = coloured_file[1]
    back = api.model_of(obj)
    assert model_diff(back, truth) == [] and back.colors.tobytes() == truth.colors.tobytes()
    mesh = obj.data
    assert all(mesh.attributes.get(a) is not None for a in datablock.COLOR_ATTRS)
    assert mesh.color_attributes.active_color_name == datablock.RENDER_COLOR_ATTR
    n = truth.node_count
    np.testing.assert_allclose(display_colours(mesh)[:n, :3], truth.colors, atol=1e-7)
    assert datablock.mesh_matches_model(mesh, truth)
    plain = truth.copy()
    plain.colors = None
    assert not datablock.mesh_matches_model(mesh, plain)


def test_colours_survive_save_and_reload(obj, coloured_file, tmp_path):
    truth = coloured_file[1]
    name = obj.name
    blend = str(tmp_path / "colours.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)  # save_pre writes the render geometry too
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=blend)
    again = bpy.data.objects[name]
    back = api.model_of(again)
    assert back.colors.tobytes() == truth.colors.tobytes()
    mesh = again.data
    v = datablock.render_vertex_count(mesh)
    assert v > 100 and mesh.color_attributes.active_color_name == datablock.RENDER_COLOR_ATTR
    rows = slice(truth.node_count + datablock.N_CORNERS, None)
    rgba, co = display_colours(mesh)[rows], positions(mesh)[rows]
    assert np.all(rgba[co[:, 0] < -0.25, 0] > 0.9) and np.all(rgba[co[:, 0] > 0.25, 2] > 0.9)


def test_update_render_geometry_writes_red_and_blue_by_side(obj, coloured_file):
    truth = coloured_file[1]
    make_active(obj)
    result, error = operator_call(bpy.ops.object.slim_update_render_geometry, 'EXEC_DEFAULT')
    assert result == {'FINISHED'}, error
    mesh = obj.data
    v = datablock.render_vertex_count(mesh)
    assert v > 100
    rows = slice(truth.node_count + datablock.N_CORNERS, None)
    rgba, co = display_colours(mesh)[rows], positions(mesh)[rows]
    left, right = rgba[co[:, 0] < -0.25], rgba[co[:, 0] > 0.25]
    assert len(left) > 20 and len(right) > 20
    assert np.all(left[:, 0] > 0.9) and np.all(left[:, 2] < 0.1)
    assert np.all(right[:, 2] > 0.9) and np.all(right[:, 0] < 0.1)
    assert np.all(rgba[:, 3] == 1.0)
    group = mesh.color_attributes
    assert group.active_color_name == datablock.RENDER_COLOR_ATTR
    assert group[group.render_color_index].name == datablock.RENDER_COLOR_ATTR
    assert model_diff(api.model_of(obj), truth) == [] and api.model_of(obj).colors.tobytes() == truth.colors.tobytes()
    # Apply Transform rewrites the data: colours stay with their nodes.
    obj.location = (0.0, 0.0, 0.0)
    obj.scale = (2.0, 2.0, 2.0)
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    datablock.sync_carrier(obj.data)  # what the depsgraph handler (blender/sync.py) does
    moved = api.model_of(obj)
    np.testing.assert_allclose(moved.centers, 2.0 * truth.centers, atol=1e-6)  # fitted from float32 vertices
    assert moved.colors.tobytes() == truth.colors.tobytes()


def test_a_model_without_colours_gets_no_colour_attributes(empty_file):
    sphere = import_sample(str(REPO / "sample_models" / "sphere.slim"))
    sphere.slim.render_resolution = RES
    render_geometry.update([sphere])
    names = {a.name for a in sphere.data.attributes}
    assert not names & set(datablock.COLOR_ATTRS + (datablock.RENDER_COLOR_ATTR,))
    assert api.model_of(sphere).colors is None


def test_a_missing_colour_attribute_is_refused_by_name(obj):
    obj.data.attributes.remove(obj.data.attributes["slim_cg"])
    with pytest.raises(SlimFormatError, match="node colour attribute.*slim_cg missing"):
        api.model_of(obj)


@pytest.mark.parametrize("color_type", ["VERTEX", "MATERIAL"])
def test_workbench_attribute_mode_renders_the_scan_colours(obj, tmp_path, color_type):
    """F12 with Workbench, colour mode Attribute (VERTEX in the API): red on
    the left (x < 0), blue on the right; Material mode stays grey."""
    scene = bpy.context.scene
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, 0.0, 8.0)  # looking down -z: x to the right, y up
    scene.camera = camera
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.light = 'FLAT'
    scene.display.shading.color_type = color_type
    scene.render.resolution_x = scene.render.resolution_y = 48
    scene.render.filepath = str(tmp_path / "frame.png")
    bpy.ops.render.render(write_still=True)  # render_pre makes the render mesh
    image = bpy.data.images.load(scene.render.filepath)
    rgb = np.array(image.pixels[:]).reshape(48, 48, 4)[..., :3]
    background = rgb[0, 0]
    surface = np.abs(rgb - background).max(axis=2) > 0.05
    left, right = rgb[:, :20][surface[:, :20]], rgb[:, 28:][surface[:, 28:]]
    assert len(left) > 30 and len(right) > 30
    if color_type == "VERTEX":
        assert np.mean(left[:, 0] > 2 * left[:, 2] + 0.1) > 0.95
        assert np.mean(right[:, 2] > 2 * right[:, 0] + 0.1) > 0.95
    else:
        assert np.abs(left[:, 0] - left[:, 2]).max() < 0.05 and np.abs(right[:, 0] - right[:, 2]).max() < 0.05


@pytest.mark.parametrize("color_type, domain", [('BYTE_COLOR', 'CORNER'), ('FLOAT_COLOR', 'POINT')])
def test_fitting_a_painted_mesh_gives_its_colours_to_the_nodes(empty_file, color_type, domain):
    """api.fit_object (the Fit operator's reading) takes the active colour
    attribute: a torus painted red where x < 0 and blue where x > 0."""
    bpy.ops.mesh.primitive_torus_add(major_segments=64, minor_segments=24, major_radius=1.0, minor_radius=0.35)
    sphere = bpy.context.active_object
    mesh = sphere.data
    attr = mesh.color_attributes.new("Paint", color_type, domain)
    mesh.color_attributes.active_color = attr
    co = positions(mesh)
    if domain == 'CORNER':
        where = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.loops.foreach_get("vertex_index", where)
        x = co[where, 0]
    else:
        x = co[:, 0]
    rgba = np.where((x < 0)[:, None], [[1.0, 0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0, 1.0]]).astype(np.float32)
    attr.data.foreach_set("color", rgba.ravel())
    model = api.fit_object(bpy.context, sphere)
    assert model.colors is not None and model.colors.shape == (model.node_count, 3)
    one_side = np.abs(model.centers[:, 0]) > model.radii  # supports that stay on one side
    left, right = one_side & (model.centers[:, 0] < 0), one_side & (model.centers[:, 0] > 0)
    assert left.sum() > 10 and right.sum() > 10
    assert np.all(model.colors[left, 0] > 0.9) and np.all(model.colors[left, 2] < 0.1)
    assert np.all(model.colors[right, 2] > 0.9) and np.all(model.colors[right, 0] < 0.1)
    bare = bpy.data.objects.new("bare", bpy.data.meshes.new_from_object(sphere))
    bare.data.color_attributes.remove(bare.data.color_attributes["Paint"])
    bpy.context.collection.objects.link(bare)
    assert api.fit_object(bpy.context, bare).colors is None
