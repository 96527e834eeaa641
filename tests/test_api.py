"""The scripting API (slim_addon/api.py) from plain Python: it imports
without bpy, and load, save, fit, fit_report, to_mesh and render give what
the core gives for the same input. That the operators give what the API
gives: tests/bpy_inprocess/test_inprocess_api.py."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from slim_addon import api
from slim_addon.core.errors import SlimFormatError, SlimInputError
from slim_addon.core.formats.scan_io import scan_from_arrays
from slim_addon.core.mesh import polygonize
from slim_addon.core.mesh.field import SlimField
from slim_addon.core.mesh.polygonize import zero_set_distance
from slim_addon.core.render import Camera, RenderOptions, raycast
from slim_verify.blender_runner import REPO

SAMPLES = REPO / "sample_models"
FIELDS = ("centers", "radii", "degrees", "coeffs", "parents", "errors")


def same_arrays(a, b) -> bool:
    return all(getattr(a, f).dtype == getattr(b, f).dtype and np.array_equal(getattr(a, f), getattr(b, f))
               for f in FIELDS)


@pytest.fixture(scope="module")
def torus_points():
    """4,000 points on a torus (R 1, r 0.35) with their unit normals."""
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0.0, 2 * np.pi, (2, 4000))
    ring = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], axis=1)
    normals = np.cos(v)[:, None] * ring + np.sin(v)[:, None] * np.array([0.0, 0.0, 1.0])
    return ring + 0.35 * normals, normals


@pytest.fixture(scope="module")
def fitted(torus_points):
    points, normals = torus_points
    return api.fit(points, normals=normals, tolerance=0.002)


def test_importing_the_api_does_not_import_bpy():
    code = "import sys, slim_addon.api; sys.exit('bpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_load_and_save_round_trip(tmp_path):
    model = api.load(SAMPLES / "torus.slim")
    assert api.save(model, tmp_path / "copy.slim") == []
    again = api.load(tmp_path / "copy.slim")
    assert same_arrays(again, model) and again.metadata == model.metadata
    assert api.save(model, tmp_path / "copy.slim2t") == []  # quadrics only: .slim2t holds them
    assert np.array_equal(api.load(tmp_path / "copy.slim2t").degrees, model.degrees)
    with pytest.raises(SlimFormatError):
        api.load(tmp_path / "missing.slim")


def test_fit_arrays_scan_and_file_agree(torus_points, tmp_path):
    points, _ = torus_points
    from_array = api.fit(points, tolerance=0.004, max_degree=2)
    from_scan = api.fit(scan_from_arrays(points), tolerance=0.004, max_degree=2)
    np.savetxt(tmp_path / "torus.xyz", points, fmt="%.17g")
    from_file = api.fit(tmp_path / "torus.xyz", tolerance=0.004, max_degree=2)
    assert from_array.node_count > 20 and int(from_array.degrees.max()) <= 2
    assert same_arrays(from_array, from_scan) and same_arrays(from_array, from_file)


def test_fit_meets_its_tolerance(fitted, torus_points):
    points, normals = torus_points
    tolerance = fitted.metadata["fit"]["tolerance"]
    assert tolerance == pytest.approx(0.002 * fitted.metadata["fit"]["diag"])
    report = api.fit_report(fitted, points, normals)
    assert report["unmatched"] == 0 and report["count"] == len(points)
    assert report["max"] <= 1.5 * tolerance and report["rms"] < 0.5 * tolerance
    estimated = api.fit_report(fitted, points)  # normals estimated: the same distances, nearly
    assert estimated["unmatched"] == 0 and estimated["max"] <= 2.0 * tolerance


def test_fit_refuses_bad_input(torus_points, tmp_path):
    points, normals = torus_points
    with pytest.raises(SlimInputError, match="bad fit option"):
        api.fit(points, tolerance=0.01, no_such_option=1)
    with pytest.raises(SlimInputError, match="array of points"):
        api.fit(scan_from_arrays(points), normals=normals)
    with pytest.raises(SlimInputError, match="at least 3"):
        api.fit(points[:2])
    with pytest.raises(SlimInputError, match="tolerance"):
        api.fit(points, tolerance=0.7)


def test_to_mesh_is_the_polygonizer(fitted):
    mesh = api.to_mesh(fitted, resolution=0.02)
    core = polygonize(fitted, 0.02, relative=True)
    for name in ("vertices", "faces", "normals"):
        assert np.array_equal(getattr(mesh, name), getattr(core, name)), name
    assert mesh.topology()["watertight"]
    assert zero_set_distance(SlimField(fitted), mesh.vertices).max() < 1e-6 * fitted.diagonal()


def test_render_is_the_reference_ray_caster():
    model = api.load(SAMPLES / "sphere.slim")
    buffers = api.render(model, size=(40, 30), shading="normal")
    center, radius = model.bounding_sphere()
    reference = raycast.render(model, Camera.framing(center, radius, 40, 30), RenderOptions(shading="normal"))
    assert buffers["mask"].shape == (30, 40) and buffers["mask"].sum() > 50
    for key in ("mask", "depth", "normal", "color"):
        assert np.array_equal(buffers[key], reference[key], equal_nan=True), key
    with pytest.raises(SlimInputError, match="backend"):
        api.render(model, backend="vulkan")


def test_the_readme_example_runs_as_written(tmp_path):
    """README's Scripting example, run from the repository root in a fresh
    Python: it prints the mesh's face count and watertightness, then the
    refit's node count and worst distance."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Scripting"):text.index("## Command line")]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    code = code.replace('"/tmp/torus_refit.slim"', repr(str(tmp_path / "torus_refit.slim")))
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    faces, watertight, nodes, worst = done.stdout.split()
    assert int(faces) > 10_000 and watertight == "True" and int(nodes) > 10 and float(worst) > 0
    assert api.load(tmp_path / "torus_refit.slim").node_count == int(nodes)
