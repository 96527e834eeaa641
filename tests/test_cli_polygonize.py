"""`python -m slim_addon polygonize` (cli/cmd_polygonize.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from slim_addon.cli.main import main
from slim_verify import shapes
from slim_addon.core.formats.model_io import save_model


@pytest.fixture(scope="module")
def sphere_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "sphere.slim"
    save_model(shapes.sphere(radius=1.0, n_nodes=320), path)
    return path


def test_polygonize_writes_a_watertight_mesh_and_a_full_report(sphere_file, tmp_path, capsys):
    out, report = tmp_path / "sphere.ply", tmp_path / "report.json"
    scan_points, _ = shapes.sample_scan(shapes.Sphere(radius=1.0), 4000, noise=0.002, seed=1)
    scan = tmp_path / "scan.ply"
    trimesh.PointCloud(scan_points).export(scan)
    code = main(["polygonize", str(sphere_file), "-o", str(out), "--resolution", "0.06",
                 "--reference", str(scan), "--report", str(report)])
    assert code == 0
    assert "watertight yes" in capsys.readouterr().out
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and mesh.euler_number == 2
    assert np.abs(np.linalg.norm(mesh.vertices, axis=1) - 1).max() < 1e-6  # float32 file
    data = json.loads(report.read_text())
    assert data["vertices"] == len(mesh.vertices) and data["faces"] == len(mesh.faces)
    assert data["watertight"] is True and data["winding_consistent"] is True and data["euler_number"] == 2
    assert data["seconds"] > 0 and data["resolution"] == pytest.approx(0.06)
    zero = data["distance_to_zero_set"]
    assert zero["vertices"]["max"] < 1e-9 and zero["vertices_along_gradient"]["max"] < 1e-9
    assert 0 < zero["face_centroids"]["rms"] <= zero["face_centroids"]["max"] < 0.06
    ref = data["reference"]
    assert ref["points"] == 4000 and ref["points_beyond_reach"] == 0
    # Noise of 0.002 plus the chords of the mesh: rms close to the noise.
    assert 0.001 < ref["rms"] < 0.004 and ref["max"] < 0.02


def test_relative_adaptive_obj_and_unoriented_input(tmp_path, capsys):
    model = shapes.sphere(radius=1.0, n_nodes=320)
    model.coeffs = model.coeffs * np.random.default_rng(2).choice([-1.0, 1.0], model.node_count)[:, None]
    model.oriented = False
    path = tmp_path / "scrambled.slim2t"
    save_model(model, path)
    out, report = tmp_path / "mesh.obj", tmp_path / "r.json"
    code = main(["polygonize", str(path), "-o", str(out), "--resolution", "0.03", "--relative",
                 "--adaptive", "--tolerance", "0.002", "--report", str(report)])
    assert code == 0
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and mesh.volume > 0  # oriented outwards
    data = json.loads(report.read_text())
    assert data["adaptive"] is True and data["stats"]["tolerance"] == 0.002
    assert data["orientation"]["flipped_nodes"] > 0


def test_errors_are_one_line_with_exit_code_1(sphere_file, tmp_path, capsys):
    cases = [
        ["polygonize", str(tmp_path / "missing.slim"), "-o", str(tmp_path / "m.ply")],
        ["polygonize", str(sphere_file), "-o", str(tmp_path / "m.ply"), "--relative"],
        ["polygonize", str(sphere_file), "-o", str(tmp_path / "m.ply"), "--tolerance", "0.1"],
        ["polygonize", str(sphere_file), "-o", str(tmp_path / "m.ply"), "--resolution", "0.5", "--relative",
         "--report", str(tmp_path / "r.json"), "--reference", str(tmp_path / "nothing.ply")],
        ["polygonize", str(sphere_file), "-o", str(tmp_path / "no_folder" / "m.ply"), "--resolution", "0.5"],
    ]
    for argv in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and "Traceback" not in err[0], (argv, err)
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "m.ply").exists()


@pytest.mark.parametrize("argv", [
    ["polygonize", "model.slim", "-o", "mesh.stl"],
    ["polygonize", "model.slim", "-o", "mesh.ply", "--resolution", "-1"],
    ["polygonize", "model.slim", "-o", "mesh.ply", "--report", "report.txt"],
    ["polygonize", "model.slim"],
])
def test_bad_usage_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_runs_as_a_module(sphere_file, tmp_path, repo_root):
    out = tmp_path / "m.ply"
    run = subprocess.run([sys.executable, "-m", "slim_addon", "polygonize", str(sphere_file), "-o", str(out),
                          "--resolution", "0.2"], cwd=repo_root, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert out.exists() and "faces" in run.stdout
