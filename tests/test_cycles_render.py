"""A polygonized SLIM renders in Cycles (CPU, background bpy) with the same
silhouette as the CPU reference ray caster of the SLIM itself."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slim_verify import blender_runner
from slim_verify import shapes
from slim_addon.core.render.camera import Camera
from slim_addon.core.formats.mesh_io import write_mesh
from slim_addon.core.mesh.polygonize import polygonize

SIZE = 96

# Imports the PLY into an empty scene in a fresh bpy process, matches the
# camera, renders with Cycles on the CPU and saves the alpha coverage.
CYCLES_SCRIPT = blender_runner.REPO / "slim_addon" / "cli" / "cycles_render.py"


def test_cycles_silhouette_of_the_mesh_matches_the_reference_render(tmp_path):
    reason = blender_runner.venv_missing_reason(blender_runner.VENV50)
    if reason:
        pytest.skip(reason)
    from slim_addon.core.render.raycast import render

    model = shapes.torus(major=1.0, minor=0.4, n_nodes=800, levels=1)
    mesh = polygonize(model, 0.03)
    mesh_path = tmp_path / "torus.ply"
    write_mesh(mesh_path, mesh.vertices, mesh.faces, mesh.normals)
    camera = Camera.framing((0.0, 0.0, 0.0), 1.45, SIZE, SIZE, direction=(0.3, 0.9, 0.6))  # torus extent 1.4
    camera_path = tmp_path / "camera.json"
    camera_path.write_text(json.dumps({**camera.to_json(), "width": SIZE, "height": SIZE}))

    out = tmp_path / "out"
    run = blender_runner.run_bpy(CYCLES_SCRIPT, mesh_path, camera_path, out, out_dir=out).check()
    result = run.json()
    assert result["faces"] == len(mesh.faces) and result["vertices"] == len(mesh.vertices)
    cycles_mask = np.load(tmp_path / "out" / "alpha.npy") > 0.5
    reference_mask = render(model, camera)["mask"]
    assert reference_mask.sum() > 0.3 * SIZE * SIZE  # the torus fills the frame
    iou = (cycles_mask & reference_mask).sum() / (cycles_mask | reference_mask).sum()
    print(f"IoU {iou:.4f}, {cycles_mask.sum()} vs {reference_mask.sum()} pixels")
    assert iou >= 0.98, iou
