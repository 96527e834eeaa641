"""The real viewport: a Blender binary with its UI under Xvfb (Debian
trixie's 4.3 with OpenGL, `make gui-env`; sid's 5.2 LTS with OpenGL and with
Vulkan through Mesa's lavapipe, `make sid-env`). The built extension is
installed and enabled, the torus sample imported and a cube placed partly in
front of it; the screenshots must show the surface drawn in its colour, hidden
by the cube exactly where the cube is nearer, and hiding the cube where the
surface is nearer, in a perspective and an orthographic view. Frame Selected
centres on the surface's bounds. Run one lane alone with `-k blender52-vulkan`."""

import numpy as np
import pytest

from slim_addon.core.model.colours import linear_to_srgb
from slim_verify import blender_runner
from slim_verify.blender_runner import REPO, erode_mask, read_ppm

SCRIPT = REPO / "tests" / "blender_scripts" / "slim_gui.py"
TORUS_COLOR = (0.9, 0.25, 0.15)  # the script's torus.color
EDGE = 3  # pixels left out around every silhouette and depth crossing (antialiasing)
# Lanes whose session stops after the two views (slim_gui.py --composite-only):
# a GUI session under lavapipe costs about twice OpenGL's, and what differs
# per backend is the draw handler's drawing and compositing; the modal fit,
# Apply Transform and the panels are the same Python on every backend and
# run on the OpenGL lanes.
COMPOSITE_ONLY = {("5.2", "vulkan")}


@pytest.fixture(scope="module", params=blender_runner.binary_lane_params(backends=True))
def gui_run(request, tmp_path_factory, extension_zip):
    version, backend = request.param
    reason = blender_runner.chroot_missing_reason(version)
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("gui")
    extra = ["--composite-only"] if (version, backend) in COMPOSITE_ONLY else []
    run = blender_runner.run_blender_gui(SCRIPT, extension_zip, *extra, out_dir=out, binds=[extension_zip.parent],
                                         timeout=480, blender=version, gpu_backend=backend).check()
    # A failing draw callback, panel or handler prints a traceback but does not stop Blender.
    assert blender_runner.tracebacks(run.stdout + run.stderr) == [], (run.stdout + run.stderr)[-3000:]
    output = (run.stdout + run.stderr).replace("SLIM: applied the carrier's transform", "")
    assert "SLIM:" not in output, output[-3000:]
    report = run.json()
    report["lane"] = {"version": version, "backend": backend.upper(), "composite_only": bool(extra)}
    return report, out


def srgb255(linear):
    """Display values (0..255) of linear colours: how Blender shows them."""
    return 255 * linear_to_srgb(linear)


def full_session(gui_run):
    """The report of a lane that ran the whole session; skips the others."""
    report, out = gui_run
    if report["lane"]["composite_only"]:
        pytest.skip("this lane checks the draw handler's compositing only (COMPOSITE_ONLY)")
    return report, out


def test_gui_setup(gui_run):
    report, _ = gui_run
    assert report["blender"].startswith(report["lane"]["version"])
    assert report["install"] == ["FINISHED"]
    assert report["torus"] == ["torus", 1017, "BOUNDS"]  # until the keeper makes render rows
    assert report["gpu"]["backend"] == report["lane"]["backend"]


def test_panel_stats(gui_run):
    report, _ = full_session(gui_run)
    assert report["panel_drawn"]
    stats = report["panel_stats"]
    assert stats["nodes"] == 1017 and stats["leaves"] == 800 and 0 < stats["drawn_nodes"] <= 1017
    assert stats["frames"] > 3 and stats["ms"] > 0 and stats["error"] == ""


def test_panel_follows_the_viewport_after_a_zoom(gui_run):
    report, _ = full_session(gui_run)
    follows = report["panel_follows"]
    assert follows["redraws"] > 0 and follows["drawn_nodes"] < 800  # the zoomed-out cut
    assert follows["shown"] == follows["drawn_nodes"]


def test_fit_operator_runs_modally_in_the_ui(gui_run):
    report, _ = full_session(gui_run)
    dialog = report["fit_dialog"]  # the menu's way: options first, nothing runs yet
    assert dialog["result"] == ["RUNNING_MODAL"] and "OBJECT_OT_slim_fit" not in dialog["modal_operators"]
    assert "Torus_slim" not in dialog["objects"]
    fit = report["fit_modal"]  # the dialog's OK
    assert fit["started"] == ["RUNNING_MODAL"] and "OBJECT_OT_slim_fit" in fit["modal_operators"]
    assert fit["node_count"] > 20 and fit["source_hidden"]
    # Apply Transform on the result (it sat at z = 2.5) moves its nodes instead.
    assert report["apply"]["z_shift"] == pytest.approx(2.5, abs=1e-4)
    assert report["apply"]["location"] == [0.0, 0.0, 0.0]


def test_frame_selected_uses_the_surface_bounds(gui_run):
    report, _ = gui_run
    # The torus's leaf support box is centred at (0, 0, 0.002).
    assert report["framed_location"] == pytest.approx([0.0, 0.0, 0.0019], abs=0.01)
    assert 2.0 < report["framed_distance"] < 10.0


@pytest.mark.parametrize("view", ["PERSP", "ORTHO"])
def test_surface_and_cube_occlude_each_other(gui_run, view):
    report, out = gui_run
    info = report[view]
    assert info["has_buffers"] and info["stats"]["drawn_nodes"] > 0
    x, top, w, h = info["region"]
    shot = read_ppm(out / f"view_{view.lower()}.ppm").astype(int)[top:top + h, x:x + w]
    with np.load(out / f"view_{view.lower()}.npz") as data:
        slim_mask, slim_depth, cube_depth = data["slim_mask"], data["slim_depth"], data["cube_depth"]
    r, g, b = shot[..., 0], shot[..., 1], shot[..., 2]
    looks_slim = (r - g > 25) & (r > 50)  # the torus is drawn red-orange, shaded down to dark red
    looks_cube = (g - r > 60) & (g > 120)  # the cube is flat green

    slim_depth = np.where(slim_mask, slim_depth, np.inf)
    margin = 0.01
    slim_front = erode_mask(slim_mask & (slim_depth < cube_depth - margin), EDGE)
    cube_front = erode_mask(np.isfinite(cube_depth) & (cube_depth < slim_depth - margin), EDGE)
    slim_over_cube = slim_front & np.isfinite(cube_depth)
    cube_over_slim = cube_front & slim_mask
    # The scene really has all three cases.
    assert slim_front.sum() > 20000
    assert slim_over_cube.sum() > 300, "the surface should hide part of the cube"
    assert cube_over_slim.sum() > 300, "the cube should hide part of the surface"
    # Each pixel shows whichever is nearer.
    assert looks_slim[slim_front].mean() > 0.99
    assert looks_slim[slim_over_cube].mean() > 0.99
    assert looks_cube[cube_over_slim].mean() > 0.99
    assert looks_cube[cube_front].mean() > 0.99
    # Flat lighting, as Blender draws meshes: the object's colour unlit
    # (shaded looks: tests/test_blender_gui_object.py).
    flat = np.abs(shot[slim_front] - srgb255(TORUS_COLOR)).max(axis=1)
    assert np.percentile(flat, 99) <= 4
    # No halo: in a 30-pixel band around the silhouettes the background stays grey.
    empty = ~slim_mask & ~np.isfinite(cube_depth)
    band = erode_mask(empty, EDGE) & ~erode_mask(empty, 30)
    assert band.sum() > 10000
    assert not looks_slim[band].any()
