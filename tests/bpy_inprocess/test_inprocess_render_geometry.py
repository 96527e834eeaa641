"""Render geometry (slim_addon/blender/render_geometry.py, datablock layout 2)
in process, bpy 5.0.1: the render mesh lives in the carrier after the node
rows without touching the SLIM arrays; it is stale after any write of the
SLIM data or a change of the resolution; render_pre and save_pre bring it up
to date; layout-1 blocks still load; the operator updates, skips failing
objects by name and leaves the scene as it was on cancel. Renders from the
pixels (Cycles, EEVEE, Workbench, the 4.3 binary, a file without the add-on)
are in tests/test_render_geometry.py."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_inprocess.bpy_lane import import_sample, make_active, model_diff, operator_call  # noqa: E402
from slim_addon import api  # noqa: E402
from slim_addon.blender import datablock, render_geometry  # noqa: E402
from slim_addon.core.errors import SlimCancelled, SlimError, SlimFormatError  # noqa: E402
from slim_verify.blender_runner import REPO  # noqa: E402

SPHERE = str(REPO / "sample_models" / "sphere.slim")
RES = 0.05  # coarse: a few thousand triangles, fast


@pytest.fixture
def sphere(empty_file):
    obj = import_sample(SPHERE)
    obj.slim.render_resolution = RES
    return obj


def faces_of(mesh) -> np.ndarray:
    loops = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    return loops


def test_render_rows_follow_the_nodes_and_leave_the_arrays_bit_for_bit(sphere):
    mesh, truth = sphere.data, api.model_of(sphere)
    assert datablock.render_key(mesh) == "" and len(mesh.polygons) == 0
    report = render_geometry.update([sphere])
    assert report.failed == [] and len(report.updated) == 1 and "'sphere'" in report.updated[0]
    n = truth.node_count
    v = datablock.render_vertex_count(mesh)
    assert v > 100 and len(mesh.vertices) == n + datablock.N_CORNERS + v
    assert mesh[datablock.PROP_LAYOUT] == 2 and len(mesh.polygons) > v  # a closed surface: F ~ 2V
    loops = faces_of(mesh)
    assert loops.min() == n + datablock.N_CORNERS and loops.max() == len(mesh.vertices) - 1
    assert model_diff(api.model_of(sphere), truth) == []
    assert datablock.mesh_matches_model(mesh, truth)
    assert render_geometry.is_current(mesh, RES)
    # The render vertices lie on the unit sphere (the sample), within the mesh's error.
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    radius = np.linalg.norm(co.reshape(-1, 3)[n + 2:], axis=1)
    bound = float(mesh[datablock.PROP_RENDER_ERROR]) + 1e-3
    assert np.abs(radius - np.median(radius)).max() < 5 * bound
    assert render_geometry.update([sphere]).updated == []  # current: nothing to do


def test_any_write_of_the_data_or_the_resolution_makes_it_stale(sphere):
    mesh = sphere.data
    render_geometry.update([sphere])
    sphere.slim.render_resolution = 0.06
    assert not render_geometry.is_current(mesh, render_geometry.setting_of([sphere]))
    render_geometry.update([sphere])
    assert render_geometry.is_current(mesh, 0.06)
    model = api.model_of(sphere)
    datablock.write_model_to_mesh(mesh, model)  # what a refit or reimport does
    assert datablock.render_vertex_count(mesh) == 0 and len(mesh.polygons) == 0
    assert not render_geometry.is_current(mesh, 0.06)
    assert render_geometry.stale_objects([sphere]) == [sphere]


def test_apply_transform_moves_the_arrays_and_drops_the_render_rows(sphere):
    render_geometry.update([sphere])
    make_active(sphere)
    sphere.scale = (2.0, 2.0, 2.0)
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    bpy.context.view_layer.update()  # sync.py writes the moved carrier back
    model = api.model_of(sphere)
    assert model.radii.max() == pytest.approx(2 * api.load(SPHERE).radii.max(), rel=1e-5)
    assert not render_geometry.is_current(sphere.data, RES)


def test_edited_render_rows_are_refused_with_the_counts(sphere):
    render_geometry.update([sphere])
    mesh = sphere.data
    mesh[datablock.PROP_RENDER_VERTICES] = datablock.render_vertex_count(mesh) - 1
    with pytest.raises(SlimFormatError, match="render vertices"):
        datablock.model_from_mesh(mesh)


def test_layout_1_blocks_still_load_and_get_render_rows(sphere):
    mesh, truth = sphere.data, api.model_of(sphere)
    mesh[datablock.PROP_LAYOUT] = 1
    del mesh[datablock.PROP_RENDER_VERTICES]
    assert model_diff(datablock.model_from_mesh(mesh), truth) == []
    render_geometry.update([sphere])
    assert mesh[datablock.PROP_LAYOUT] == 2 and datablock.render_vertex_count(mesh) > 0
    assert model_diff(datablock.model_from_mesh(mesh), truth) == []


def test_save_pre_writes_current_geometry_into_the_file(sphere, tmp_path):
    path = str(tmp_path / "farm.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["sphere"]
    assert render_geometry.is_current(obj.data, RES) and len(obj.data.polygons) > 100
    assert model_diff(api.model_of(obj), api.load(SPHERE)) == []


def test_render_pre_generates_before_a_background_render(sphere, tmp_path):
    scene = bpy.context.scene
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, -6.0, 0.0)
    camera.rotation_euler = (np.pi / 2, 0.0, 0.0)
    scene.camera = camera
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.filepath = str(tmp_path / "frame.png")
    assert not render_geometry.is_current(sphere.data, RES)
    bpy.ops.render.render(write_still=True)
    assert render_geometry.is_current(sphere.data, RES)
    image = bpy.data.images.load(scene.render.filepath)
    pixels = np.array(image.pixels[:]).reshape(32, 32, 4)
    assert pixels[16, 16, :3].std() < 0.1 and abs(pixels[16, 16, :3].mean() - pixels[1, 1, :3].mean()) > 0.05


def test_operator_updates_and_skips_a_failing_object_by_name(sphere, monkeypatch):
    other = import_sample(SPHERE)
    other.name = "broken"
    other.slim.render_resolution = RES
    render_geometry.update([sphere, other])
    for obj in (sphere, other):
        obj.slim.render_resolution = 0.06  # both out of date; one will fail
    real = render_geometry.build_mesh

    def build(model, resolution, progress=None):
        build.calls += 1
        if build.calls == 1:
            raise SlimError("a sheet thinner than a cell")
        return real(model, resolution, progress)

    build.calls = 0
    monkeypatch.setattr(render_geometry, "build_mesh", build)
    result, error = operator_call(bpy.ops.object.slim_update_render_geometry, 'EXEC_DEFAULT')
    assert result == {'FINISHED'} and error == ""
    current = {o.name: render_geometry.is_current(o.data, 0.06) for o in (sphere, other)}
    assert sorted(current.values()) == [False, True]  # one failed, the other is current
    failed = next(o for o in (sphere, other) if not current[o.name])
    assert len(failed.data.polygons) == 0  # its old, stale render mesh is gone: it renders without it
    assert datablock.render_vertex_count(failed.data) == 0
    result, _ = operator_call(bpy.ops.object.slim_update_render_geometry, 'EXEC_DEFAULT')
    assert all(render_geometry.is_current(o.data, 0.06) for o in (sphere, other))


def test_failure_report_names_the_object_and_the_reason(sphere, monkeypatch):
    def build(model, resolution, progress=None):
        raise SlimError("a sheet thinner than a cell")

    monkeypatch.setattr(render_geometry, "build_mesh", build)
    lines = []
    report = render_geometry.update([sphere], log=lines.append)
    assert report.failed == ["'sphere': a sheet thinner than a cell"]
    assert lines == ["SLIM: 'sphere': a sheet thinner than a cell; rendering without it"]


def test_cancel_leaves_the_scene_as_it_was(sphere, monkeypatch):
    render_geometry.update([sphere])
    sphere.slim.render_resolution = 0.07
    before = (len(sphere.data.vertices), datablock.render_key(sphere.data))

    def cancelled(model, resolution, progress=None):
        raise SlimCancelled("render geometry update cancelled")

    monkeypatch.setattr(render_geometry, "build_mesh", cancelled)
    result, _ = operator_call(bpy.ops.object.slim_update_render_geometry, 'EXEC_DEFAULT')
    assert result == {'CANCELLED'}
    assert (len(sphere.data.vertices), datablock.render_key(sphere.data)) == before


def render_rows(mesh) -> tuple[np.ndarray, np.ndarray]:
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co, faces_of(mesh)


def test_a_resolution_tried_before_or_the_same_model_again_reuses_its_render_mesh(sphere):
    """Back to a resolution already tried, or the same model imported again:
    the mesh made then (render_geometry.MESHES), with the same rows."""
    render_geometry.MESHES.clear()
    lines = [render_geometry.update([sphere]).updated[0]]
    first = render_rows(sphere.data)
    sphere.slim.render_resolution = 0.08
    lines.append(render_geometry.update([sphere]).updated[0])
    sphere.slim.render_resolution = RES
    lines.append(render_geometry.update([sphere]).updated[0])
    again = import_sample(SPHERE)
    again.slim.render_resolution = RES
    lines.append(render_geometry.update([again]).updated[0])
    assert ["reused" in line for line in lines] == [False, False, True, True], lines
    for obj in (sphere, again):
        co, faces = render_rows(obj.data)
        assert np.array_equal(co, first[0]) and np.array_equal(faces, first[1])
    assert float(sphere.data[datablock.PROP_RENDER_ERROR]) > 0


def test_linked_duplicates_share_one_render_mesh_at_the_finest_setting(sphere):
    make_active(sphere)
    bpy.ops.object.duplicate(linked=True)
    twin = bpy.context.view_layer.objects.active
    assert twin.data is sphere.data
    twin.slim.render_resolution = 0.04
    tasks = render_geometry.plan([sphere, twin])
    assert len(tasks) == 1 and tasks[0].resolution == pytest.approx(0.04)
    render_geometry.update([sphere, twin])
    assert render_geometry.is_current(sphere.data, 0.04)


def test_the_automatic_resolution_is_the_render_meshers_default(empty_file):
    from slim_addon.core.mesh.render_mesh import default_render_resolution

    obj = import_sample(SPHERE)
    rna = bpy.types.Object.bl_rna.properties["slim"].fixed_type.properties["render_resolution"]
    assert rna.default == 0.0 and obj.slim.render_resolution == 0.0  # 0: automatic
    (task,) = render_geometry.plan([obj])
    assert task.resolution == default_render_resolution(api.model_of(obj))
    assert task.key.endswith("res auto")


class _Layout:
    """Records what a panel draws: labels, props and operators."""

    def __init__(self, log=None):
        self.log = [] if log is None else log

    def column(self, **_kw):
        return _Layout(self.log)

    def label(self, text="", **_kw):
        self.log.append(("label", text))

    def prop(self, _data, name, **_kw):
        self.log.append(("prop", name))

    def operator(self, idname, **_kw):
        self.log.append(("operator", idname))


def test_the_panel_shows_the_resolution_and_the_render_mesh(sphere):
    from slim_addon.blender import panels

    before = _Layout()
    panels.draw_render_geometry(before, sphere)
    assert ("prop", "render_resolution") in before.log
    assert ("operator", "object.slim_update_render_geometry") in before.log
    assert any("out of date" in text for kind, text in before.log if kind == "label")
    render_geometry.update([sphere])
    after = _Layout()
    panels.draw_render_geometry(after, sphere)
    labels = [text for kind, text in after.log if kind == "label"]
    assert f"Render mesh: {len(sphere.data.polygons):,} triangles" in labels[0]
    assert labels[1] == f"Expected error: {float(sphere.data[datablock.PROP_RENDER_ERROR]):.3g} units"


def test_rendered_shading_with_cycles_or_eevee_leaves_current_render_meshes_to_the_engine(sphere):
    """The preview steps aside only where the engine draws the object itself:
    Rendered shading, Cycles or EEVEE, a current render mesh."""
    from types import SimpleNamespace

    from slim_addon.blender import viewport_look

    rendered, solid = (SimpleNamespace(shading=SimpleNamespace(type=t)) for t in ('RENDERED', 'SOLID'))
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    assert not viewport_look.engine_draws_it(sphere, rendered)  # stale: the preview keeps it
    render_geometry.update([sphere])
    assert viewport_look.engine_draws_it(sphere, rendered)
    assert not viewport_look.engine_draws_it(sphere, solid) and not viewport_look.engine_draws_it(sphere, None)
    scene.render.engine = 'BLENDER_WORKBENCH'
    assert not viewport_look.engine_draws_it(sphere, rendered)
