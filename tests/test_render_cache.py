"""Render meshes by content (slim_addon/core/mesh/render_cache.py): the same
arrays at the same resolution give the mesh made before, any change in
what the mesh is made from makes a new one, memory stays within its bound,
and a failed build keeps nothing. The claim it rests on, that
build_render_mesh is deterministic, is checked on a real build."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from slim_addon.core.errors import SlimCancelled
from slim_addon.core.formats.model_io import load_model
from slim_addon.core.mesh.render_cache import RenderMeshCache, model_digest
from slim_addon.core.mesh.render_mesh import RenderMesh, build_render_mesh
from slim_verify.blender_runner import REPO

SPHERE = REPO / "sample_models" / "sphere.slim"


@pytest.fixture(scope="module")
def model():
    return load_model(SPHERE)


def fake_mesh(vertices: int = 10, marker: float = 0.0) -> RenderMesh:
    v = np.full((vertices, 3), marker)
    return RenderMesh(vertices=v, faces=np.zeros((2 * vertices, 3), np.int64), normals=v.copy(), cell_size=0.1,
                      expected_error=0.01, seconds=1.5, stats={"faces_before": 7})


class Maker:
    def __init__(self, vertices: int = 10):
        self.calls, self.vertices = [], vertices

    def __call__(self, model, resolution, progress):
        self.calls.append(resolution)
        return fake_mesh(self.vertices, marker=len(self.calls))


def test_the_same_content_reuses_the_mesh_and_says_so(model):
    cache, make = RenderMeshCache(), Maker()
    first, reused_first = cache.build(model, 0.05, make)
    twin = copy.deepcopy(model)  # a full duplicate: new arrays, same bits
    again, reused_again = cache.build(twin, 0.05, make)
    assert (reused_first, reused_again) == (False, True) and make.calls == [0.05]
    assert again.vertices is first.vertices and again.faces is first.faces
    assert again.stats["reused"] and again.stats["generated_seconds"] == 1.5 and again.stats["faces_before"] == 7
    assert again.seconds < 1.0 and "reused" not in first.stats


@pytest.mark.parametrize("change", ["resolution", "coeff bit", "radius", "parent", "error", "colours", "oriented"])
def test_any_change_in_what_the_mesh_is_made_from_makes_a_new_one(model, change):
    cache, make = RenderMeshCache(), Maker()
    cache.build(model, 0.05, make)
    other, resolution = copy.deepcopy(model), 0.05
    if change == "resolution":
        resolution = 0.05 * (1 + 1e-12)
    elif change == "coeff bit":
        other.coeffs.view(np.uint64)[3, 1] ^= np.uint64(1)  # one bit of one coefficient
    elif change == "radius":
        other.radii[0] *= 1.001
    elif change == "parent":
        leaf = int(np.flatnonzero(other.parents >= 0)[-1])
        other.parents[leaf] = 0 if other.parents[leaf] != 0 else -1
    elif change == "error":
        other.errors[5] += 1e-6
    elif change == "colours":
        other.colors = np.full((other.node_count, 3), 0.5)
    else:
        other.oriented = not other.oriented
    assert model_digest(other) != model_digest(model) or change == "resolution"
    mesh, reused = cache.build(other, resolution, make)
    assert not reused and len(make.calls) == 2 and mesh.vertices[0, 0] == 2


def test_metadata_is_not_part_of_the_content(model):
    other = copy.deepcopy(model)
    other.metadata = {**other.metadata, "note": "renamed in another file"}
    assert model_digest(other) == model_digest(model)


def test_memory_stays_within_the_bound_least_recently_used_first(model):
    one = fake_mesh(100).vertices.nbytes * 2 + fake_mesh(100).faces.nbytes  # bytes of one mesh
    cache, make = RenderMeshCache(max_bytes=int(2.5 * one)), Maker(100)
    for resolution in (0.01, 0.02):
        cache.build(model, resolution, make)
    cache.build(model, 0.01, make)  # 0.01 is now the most recent
    cache.build(model, 0.03, make)  # over the bound: 0.02 goes
    assert len(cache) == 2 and cache.nbytes <= cache.max_bytes
    assert cache.build(model, 0.01, make)[1] and not cache.build(model, 0.02, make)[1]
    big = RenderMeshCache(max_bytes=one // 2)
    big.build(model, 0.01, make)
    assert len(big) == 0 and not big.build(model, 0.01, make)[1]  # too large to keep: built each time


def test_a_failed_or_cancelled_build_keeps_nothing(model):
    cache = RenderMeshCache()

    def cancelled(*_):
        raise SlimCancelled("cancelled")

    with pytest.raises(SlimCancelled):
        cache.build(model, 0.05, cancelled)
    assert len(cache) == 0
    make = Maker()
    assert not cache.build(model, 0.05, make)[1] and make.calls == [0.05]


def test_the_render_mesher_is_deterministic_so_a_reused_mesh_is_the_one_it_would_make(model):
    a = build_render_mesh(model, 0.04)
    b = build_render_mesh(copy.deepcopy(model), 0.04)
    for name in ("vertices", "faces", "normals"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.expected_error == b.expected_error
