"""The SLIM data block (slim_addon/blender/datablock.py) in process, bpy
5.0.1: import, save and reload, undo and redo, duplicates, append and link,
transforms and parenting, all bit for bit; Apply Transform synced into the
arrays (blender/sync.py); corrupt blocks refused with a message naming the
problem; `obj.slim.node_count`. The same checks run from the installed zip
on bpy 5.0.1 and 4.2 in tests/test_blender_datablock.py."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
bmesh = pytest.importorskip("bmesh")

from bpy_inprocess.bpy_lane import import_sample, make_active, model_diff  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_addon.blender import datablock  # noqa: E402
from slim_addon.core.errors import SlimFormatError  # noqa: E402
from slim_addon.core.model import polynomial  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

SAMPLE_DIR = REPO / "sample_models"
SAMPLES = {"torus": "torus.slim", "torus_t": "torus.slim2t", "sphere": "sphere.slim"}
NODE_COUNTS = {"torus": 1017, "torus_t": 1017, "sphere": 421}


@pytest.fixture(scope="module")
def truth():
    return {name: api.load(SAMPLE_DIR / filename) for name, filename in SAMPLES.items()}


@pytest.fixture
def imported(empty_file):
    """The three samples imported through the operator, named by SAMPLES' keys."""
    for name, filename in SAMPLES.items():
        import_sample(str(SAMPLE_DIR / filename)).name = name
    return {name: bpy.data.objects[name] for name in SAMPLES}


def test_import_is_bit_for_bit(imported, truth):
    for name, obj in imported.items():
        assert model_diff(api.model_of(obj), truth[name]) == [], name
        assert obj.slim.node_count == NODE_COUNTS[name]
        assert obj.display_type == 'BOUNDS' and not obj.show_bounds  # until the render rows exist


def test_node_count_is_zero_and_read_only_on_other_objects(empty_file):
    plain = bpy.data.objects.new("plain", bpy.data.meshes.new("plain"))
    empty = bpy.data.objects.new("empty", None)
    for obj in (plain, empty):
        bpy.context.collection.objects.link(obj)
    assert [plain.slim.node_count, empty.slim.node_count] == [0, 0]
    with pytest.raises((AttributeError, TypeError)):
        plain.slim.node_count = 5


def test_bounds_are_the_leaves_support_box(imported, truth):
    lo, hi = truth["torus"].bounds(leaves_only=True)
    box = np.array([tuple(c) for c in imported["torus"].bound_box])
    # float32 vertex positions: the box matches to float32 rounding.
    assert max(np.abs(box.min(0) - lo).max(), np.abs(box.max(0) - hi).max()) < 1e-6


def test_transforms_and_parenting_leave_the_arrays_alone(imported, truth):
    torus = imported["torus"]
    parent = bpy.data.objects.new("parent", None)
    bpy.context.collection.objects.link(parent)
    parent.rotation_euler = (0.4, 0.2, 1.0)
    torus.parent = parent
    torus.location, torus.rotation_euler, torus.scale = (1.0, -2.0, 0.5), (0.1, 0.7, -0.3), (1.0, 2.5, 0.5)
    bpy.context.view_layer.update()
    assert model_diff(api.model_of(torus), truth["torus"]) == []


def _node_function_error(model, moved, matrix, samples=16, seed=2) -> float:
    """Largest difference, relative to the coefficients, between each node's
    polynomial at sample points and the moved node's at the mapped points."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(samples, 3))
    u *= (rng.random((samples, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = model.centers[:, None, :] + model.radii[:, None, None] * u[None]
    y = x @ matrix[:3, :3].T + matrix[:3, 3]
    u_moved = (y - moved.centers[:, None, :]) / moved.radii[:, None, None]
    before = polynomial.evaluate(model.coeffs[:, None, :], u[None])
    after = polynomial.evaluate(moved.coeffs[:, None, :], u_moved)
    return float(np.abs(after - before).max() / np.abs(model.coeffs).max())


@pytest.mark.parametrize("scale", [(1.5, 1.5, 1.5), (1.0, 2.0, 0.5)], ids=["similarity", "non_uniform"])
def test_apply_transform_is_baked_into_the_arrays(empty_file, truth, scale):
    sphere = truth["sphere"]
    obj = api.add_to_scene(bpy.context, sphere, "applied")
    obj.location, obj.rotation_euler, obj.scale = (0.5, -1.0, 2.0), (0.4, -0.2, 0.9), scale
    bpy.context.view_layer.update()
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    make_active(obj)
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    bpy.context.view_layer.update()  # sync.py's depsgraph handler bakes the map into the arrays
    baked = api.model_of(obj)
    assert np.allclose(np.array(obj.matrix_world), np.eye(4))
    assert datablock.sync_carrier(obj.data) == ""  # in step now
    # Blender applies the map to float32 vertices: float32 precision.
    assert np.abs(baked.centers - (sphere.centers @ matrix[:3, :3].T + matrix[:3, 3])).max() < 1e-5
    assert _node_function_error(sphere, baked, matrix) < 1e-5
    largest = np.linalg.svd(matrix[:3, :3], compute_uv=False).max()
    assert np.median(baked.radii / sphere.radii) == pytest.approx(largest, rel=1e-5)


def test_moving_one_vertex_is_refused(empty_file, truth):
    obj = api.add_to_scene(bpy.context, truth["sphere"], "edited")
    obj.data.vertices[5].co = (9.0, 9.0, 9.0)
    obj.data.update()
    bpy.context.view_layer.update()
    assert model_diff(api.model_of(obj), truth["sphere"]) == []
    with pytest.raises(SlimFormatError, match="edited"):
        datablock.sync_carrier(obj.data)


def test_moving_every_vertex_moves_the_model(empty_file, truth):
    """As in Edit Mode with everything selected: sync.py's handler applies the
    move to the arrays on the next depsgraph update."""
    obj = api.add_to_scene(bpy.context, truth["sphere"], "moved")
    positions = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    obj.data.vertices.foreach_get("co", positions)
    obj.data.vertices.foreach_set("co", positions + np.float32(1.0))
    obj.data.update()
    bpy.context.view_layer.update()
    moved = api.model_of(obj)
    assert np.abs(moved.centers - (truth["sphere"].centers + 1.0)).max() < 1e-5
    assert np.allclose(moved.radii, truth["sphere"].radii, rtol=1e-5)
    assert datablock.sync_carrier(obj.data) == ""


def test_save_and_reload(imported, truth, tmp_path):
    parent = bpy.data.objects.new("parent", None)
    bpy.context.collection.objects.link(parent)
    imported["torus"].parent = parent
    imported["torus"].scale = (1.0, 2.5, 0.5)
    blend = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=blend)
    for name in SAMPLES:
        assert model_diff(api.model_of(bpy.data.objects[name]), truth[name]) == [], name
    torus = bpy.data.objects["torus"]
    assert torus.slim.node_count == 1017 and torus.parent.name == "parent"
    assert list(torus.scale) == pytest.approx([1.0, 2.5, 0.5])


def test_undo_and_redo(empty_file, truth):
    bpy.ops.ed.undo_push(message="empty")
    import_sample(str(SAMPLE_DIR / "torus.slim")).name = "torus"
    bpy.data.objects["torus"].location = (3.0, 0.0, 0.0)
    bpy.ops.ed.undo_push(message="move")
    bpy.ops.ed.undo()  # back to the imported, unmoved object
    assert list(bpy.data.objects["torus"].location) == [0.0, 0.0, 0.0]
    bpy.ops.ed.undo()  # before the import
    assert len(bpy.data.objects) == 0 and len(bpy.data.meshes) == 0
    bpy.ops.ed.redo()
    bpy.ops.ed.redo()
    torus = bpy.data.objects["torus"]
    assert model_diff(api.model_of(torus), truth["torus"]) == []
    assert list(torus.location) == [3.0, 0.0, 0.0]


def test_duplicates(imported, truth):
    obj = imported["torus"]
    make_active(obj)
    bpy.ops.object.duplicate(linked=True)
    linked = bpy.context.view_layer.objects.active
    make_active(obj)
    bpy.ops.object.duplicate(linked=False)
    full = bpy.context.view_layer.objects.active
    assert linked.data == obj.data and linked != obj and full.data != obj.data
    for copy in (linked, full):
        assert model_diff(api.model_of(copy), truth["torus"]) == []
        assert copy.display_type == 'BOUNDS'


def test_append_and_link(imported, truth, tmp_path):
    blend = str(tmp_path / "library.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(blend, link=False) as (_src, dst):
        dst.objects = ["torus", "sphere"]
    for obj in dst.objects:
        bpy.context.collection.objects.link(obj)
        assert obj.library is None
        assert model_diff(api.model_of(obj), truth[obj.name]) == []
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(blend, link=True) as (_src, dst):
        dst.objects = ["torus_t"]
    linked = dst.objects[0]
    bpy.context.collection.objects.link(linked)
    assert linked.library is not None and linked.data.library is not None
    assert model_diff(api.model_of(linked), truth["torus_t"]) == []
    assert linked.slim.node_count == 1017


def _delete_vertex(mesh):
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[3]], context='VERTS')
    bm.to_mesh(mesh)
    bm.free()


def _set_float64(mesh, name, index, value):
    bits = np.empty(2 * len(mesh.vertices), dtype=np.int32)
    attr = mesh.attributes[name]
    attr.data.foreach_get("value", bits)
    bits.view(np.float64)[index] = value
    attr.data.foreach_set("value", bits)


def _set_int(mesh, name, index, value):
    values = np.empty(len(mesh.vertices), dtype=np.int32)
    mesh.attributes[name].data.foreach_get("value", values)
    values[index] = value
    mesh.attributes[name].data.foreach_set("value", values)


CORRUPTIONS = {
    "deleted_vertex": (_delete_vertex, ["423", "edited"]),
    "nan_radius": (lambda m: _set_float64(m, "slim_radius", 7, np.nan), ["node 7", "radii"]),
    "bad_parent": (lambda m: _set_int(m, "slim_parent", 0, 10 ** 6), ["parents", "out of range"]),
    "missing_attribute": (lambda m: m.attributes.remove(m.attributes["slim_k05"]), ["slim_k05"]),
    "bad_count": (lambda m: m.__setitem__("slim_node_count", "many"), ["slim_node_count"]),
    "bad_metadata": (lambda m: m.__setitem__("slim_metadata", "{not json"), ["slim_metadata"]),
    "bad_degree": (lambda m: _set_int(m, "slim_degree", 2, 7), ["node 2", "degrees"]),
}


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_corrupt_block_is_refused_with_a_message(empty_file, truth, case):
    damage, words = CORRUPTIONS[case]
    obj = api.add_to_scene(bpy.context, truth["sphere"], case)
    damage(obj.data)
    with pytest.raises(SlimFormatError) as error:
        api.model_of(obj)
    message = str(error.value)
    assert message.startswith("SLIM data of mesh ")
    for word in words:
        assert word in message


def test_an_object_that_is_not_slim_is_refused(empty_file):
    with pytest.raises(SlimFormatError, match="not a SLIM surface"):
        api.model_of(bpy.data.objects.new("nothing", None))


def test_fit_metadata_reaches_the_panel_and_survives_bad_json(empty_file):
    """The panel's outlier and worst-leaf lines read the fit's figures stored
    with the data; a mangled metadata property shows nothing, never raises."""
    from slim_addon.blender import panels

    model = api.load(SAMPLE_DIR / "sphere.slim")
    model.metadata = dict(model.metadata, fit={
        "tolerance": 0.01,
        "outliers": {"clusters": 2, "points": 37, "dropped": True, "where": []},
        "worst_leaf": {"node": 5, "error": 0.0123, "centre": [0.5, 0.25, -1.0], "radius": 0.1}})
    obj = datablock.object_from_model(bpy.context, model, "fitted")
    fit = datablock.fit_metadata(obj.data)
    assert fit["outliers"]["points"] == 37 and fit["worst_leaf"]["error"] == 0.0123

    class Column:
        def __init__(self):
            self.texts = []

        def label(self, text="", icon=None):
            self.texts.append(text)

    class Layout:
        def __init__(self):
            self.col = Column()

        def column(self, align=False):
            return self.col

    layout = Layout()
    panels.draw_stats(layout, obj)
    assert "Outliers: 37 points in 2 clusters (dropped)" in layout.col.texts
    assert "Worst leaf error: 0.0123 at (0.5, 0.25, -1)" in layout.col.texts
    obj.data[datablock.PROP_METADATA] = "{not json"
    assert datablock.fit_metadata(obj.data) == {}
    layout = Layout()
    panels.draw_stats(layout, obj)
    assert not any(t.startswith(("Outliers", "Worst")) for t in layout.col.texts)
