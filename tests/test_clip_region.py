"""The clipping region (core/render/clip_region.py) and the reference ray
caster's exact cut (raycast.render with Camera.clip_planes): validation,
the ray interval against a brute-force walk, plane transforms, camera JSON,
and an exact sphere cut open by a plane against the analytic answer."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.render import clip_region, raycast
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.options import RenderOptions
from slim_verify import shapes


def test_planes_are_validated_and_normalised():
    planes = clip_region.as_planes([[0.0, 0.0, 2.0, 4.0]])
    assert planes == pytest.approx(np.array([[0.0, 0.0, 1.0, 2.0]]))
    assert clip_region.as_planes(None) is None and clip_region.as_planes([]) is None
    for bad in ([[0, 0, 0, 1]], [[1, 2, 3]], [[np.nan, 0, 1, 0]], [[1, 0, 0, 0]] * 7, "x", [["a", 1, 2, 3]]):
        with pytest.raises(SlimInputError):
            clip_region.as_planes(bad)


def test_the_ray_interval_is_where_every_plane_keeps_the_ray():
    rng = np.random.default_rng(3)
    normals = rng.normal(size=(5, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    planes = np.c_[normals, rng.uniform(0.3, 1.5, size=5)]  # the origin inside
    origins = rng.normal(size=(400, 3))
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    n0, w0 = planes[0, :3], planes[0, 3]
    origins[0] = -n0 * (w0 + 1.0)  # ray 0 runs parallel to plane 0, outside it
    dirs[0] = np.cross(n0, [1.0, 0.0, 0.0]) / np.linalg.norm(np.cross(n0, [1.0, 0.0, 0.0]))
    t_min, t_max = clip_region.ray_interval(planes, origins, dirs, np.full(400, -3.0), np.full(400, 3.0))
    ts = np.linspace(-3, 3, 6001)
    points = origins[:, None, :] + ts[None, :, None] * dirs[:, None, :]
    inside = clip_region.contains(planes, points.reshape(-1, 3)).reshape(400, -1)
    step = ts[1] - ts[0]
    assert inside.any(axis=1).sum() > 200 and (~inside.any(axis=1)).sum() > 20
    for i in range(400):
        if inside[i].any():
            assert t_min[i] == pytest.approx(ts[inside[i]].min(), abs=step)
            assert t_max[i] == pytest.approx(ts[inside[i]].max(), abs=step)
        else:
            assert not t_min[i] <= t_max[i] or t_max[i] - t_min[i] < step
    assert t_min[0] == np.inf


def test_planes_follow_an_object_transform():
    rng = np.random.default_rng(5)
    world = clip_region.as_planes(rng.normal(size=(3, 4)))
    matrix = np.eye(4)
    matrix[:3, :3] = rng.normal(size=(3, 3))
    matrix[:3, 3] = rng.normal(size=3)
    local_points = rng.normal(size=(500, 3))
    world_points = local_points @ matrix[:3, :3].T + matrix[:3, 3]
    local = clip_region.transformed(world, matrix)
    assert np.array_equal(clip_region.contains(local, local_points), clip_region.contains(world, world_points))
    spheres = clip_region.spheres_outside(clip_region.box_planes((0, 0, 0), (1, 1, 1)),
                                          np.array([[0.5, 0.5, 0.5], [1.6, 0.5, 0.5], [1.4, 0.5, 0.5]]),
                                          np.array([0.1, 0.5, 0.5]))
    assert spheres.tolist() == [False, True, False]


def test_camera_json_keeps_the_planes():
    cam = Camera(clip_planes=[[0.0, 3.0, 0.0, 1.5]])
    data = cam.to_json()
    assert data["clip_planes"] == [[0.0, 1.0, 0.0, 0.5]]
    assert Camera.from_json(data).clip_planes == cam.clip_planes
    assert "clip_planes" not in Camera().to_json()  # files without a region keep their old form
    with pytest.raises(SlimInputError):
        Camera.from_json({"clip_planes": [[0, 0, 0, 1]]})


def test_a_sphere_cut_open_shows_its_inside_exactly():
    """Keep z <= 0.2 of the unit sphere seen from +z: where the front cap is
    cut away the rays see the far inside wall (no culling) at exactly
    z = -sqrt(1 - x^2 - y^2); with culling that inside is dropped; every
    hit lies in the region."""
    model = shapes.sphere((0.0, 0.0, 0.0), 1.0, 64)
    cam = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=2.4,
                 near=0.5, far=10.0, width=64, height=64, clip_planes=[[0.0, 0.0, -1.0, 0.2]])
    open_ = raycast.render(model, cam, RenderOptions(backface_culling=False), dtype=np.float64)
    hit = open_["mask"]
    p = open_["position"][hit]
    assert p[:, 2].max() <= 0.2 + 1e-9
    r2 = p[:, 0] ** 2 + p[:, 1] ** 2
    cut = r2 < 1 - 0.2 ** 2 - 1e-3  # rays through the cut-away cap
    assert cut.sum() > 1000
    assert np.abs(p[cut, 2] + np.sqrt(1 - r2[cut])).max() < 1e-9
    culled = raycast.render(model, cam, RenderOptions(backface_culling=True), dtype=np.float64)
    assert culled["mask"].sum() < hit.sum() - 1000
    assert culled["position"][culled["mask"]][:, 2].max() <= 0.2 + 1e-9
