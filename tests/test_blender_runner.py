"""The Blender test infrastructure itself: each way of running a script in
Blender really runs it, reaches the GPU, passes results back and reports
failures."""

import numpy as np
import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO, SCANS, read_ppm

SCRIPTS = REPO / "tests" / "blender_scripts"


def write_script(folder, text):
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "script.py"
    path.write_text(text, encoding="utf-8")
    return path


def assert_gpu_smoke(report, version_prefix, backend="OPENGL"):
    assert report["blender"].startswith(version_prefix)
    assert report["background"] is True
    assert report["backend"] == backend
    assert report["renderer"]  # e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"
    # The triangle covers the left half of the target only.
    assert report["left_pixel"] == pytest.approx([0.25, 0.5, 1.0, 1.0])
    assert report["right_pixel"] == [0.0, 0.0, 0.0, 0.0]


def test_gpu_smoke_in_bpy(bpy_venv, run_bpy):
    run = run_bpy(SCRIPTS / "gpu_smoke.py", venv=bpy_venv).check()
    assert_gpu_smoke(run.json(), blender_runner.bpy_version_prefix(bpy_venv))


def test_bpy_script_gets_arguments_and_returns_arrays(run_bpy, tmp_path):
    script = write_script(tmp_path, (
        "import sys, os, numpy, bpy, slim_addon\n"
        "numpy.savez(os.path.join(os.environ['SLIM_OUT'], 'a.npz'), args=numpy.array(sys.argv[1:]),\n"
        "            version=numpy.array(bpy.app.version))\n"
    ))
    run = run_bpy(script, "first", "second -- third").check()
    with np.load(run.out_dir / "a.npz") as data:
        assert list(data["args"]) == ["first", "second -- third"]
        assert tuple(data["version"])[:2] == (5, 0)


def test_bpy_script_failure_is_reported(run_bpy, tmp_path):
    script = write_script(tmp_path, "raise ValueError('deliberate failure')\n")
    run = run_bpy(script)
    assert run.returncode != 0
    assert "deliberate failure" in run.stderr
    with pytest.raises(AssertionError, match="deliberate failure"):
        run.check()


@pytest.mark.parametrize("lane", blender_runner.binary_lane_params(backends=True))
def test_gpu_smoke_in_blender_binary(run_blender, lane):
    version, backend = lane
    run = run_blender(SCRIPTS / "gpu_smoke.py", blender=version, gpu_backend=backend).check()
    report = run.json()
    assert_gpu_smoke(report, version, backend.upper())
    # Debian's Blender uses the suite's system Python (trixie 3.13, sid 3.14), not bpy's 3.11.
    major_minor = ".".join(report["python"].split(".")[:2])
    assert major_minor != "3.11" and (blender_runner.BINARIES[version].root / "usr" / "lib" / f"python{major_minor}").is_dir()


def test_unknown_gpu_backend_is_refused(tmp_path):
    # 4.3 is not run with Vulkan here: asking for it is an error, not a silent OpenGL run.
    with pytest.raises(ValueError, match="not tested on Blender 4.3"):
        blender_runner.run_blender(SCRIPTS / "gpu_smoke.py", out_dir=tmp_path, blender="4.3", gpu_backend="vulkan")


@pytest.mark.blender_binary
def test_blender_43_sees_repo_read_only_and_reports_failure(run_blender, tmp_path):
    script = write_script(tmp_path / "out", (
        "import json, os, sys\n"
        "import slim_addon.core.model\n"
        "try:\n"
        "    open(os.path.join(os.environ['SLIM_REPO'], 'should_not_exist'), 'w')\n"
        "    repo_writable = True\n"
        "except OSError:\n"
        "    repo_writable = False\n"
        "scans = sys.argv[1]\n"
        "json.dump({'repo_writable': repo_writable, 'scans_listing': sorted(os.listdir(scans)) if os.path.isdir(scans) else None},\n"
        "          open(os.path.join(os.environ['SLIM_OUT'], 'result.json'), 'w'))\n"
        "raise SystemExit('deliberate failure after writing')\n"
    ))
    run = run_blender(script, SCANS)
    assert run.returncode != 0
    report = run.json()
    assert report["repo_writable"] is False
    assert not (REPO / "should_not_exist").exists()
    if SCANS.is_dir():
        assert report["scans_listing"] == sorted(p.name for p in SCANS.iterdir())


@pytest.mark.parametrize("blender", blender_runner.binary_lane_params())
def test_gui_smoke_in_blender_binary_under_xvfb(run_blender_gui, blender):
    run = run_blender_gui(SCRIPTS / "gui_smoke.py", blender=blender).check()
    report = run.json()
    assert report["blender"].startswith(blender)
    assert report["background"] is False
    assert report["show_splash"] is False
    assert "VIEW_3D" in report["areas"]
    assert report["window"] == [1280, 800]  # fills the virtual screen
    assert (run.out_dir / "after.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = read_ppm(run.out_dir / "before.ppm").astype(int)
    after = read_ppm(run.out_dir / "after.ppm").astype(int)
    assert before.shape == after.shape == (800, 1280, 3)
    (x, y), (far_x, far_y) = report["sphere_px"], report["far_point_px"]
    # The sphere now covers that pixel: grey solid shading, brighter than the background.
    assert after[y, x].mean() > before[y, x].mean() + 30
    assert after[y, x].max() - after[y, x].min() <= 10
    # Far from it the viewport is as it was.
    assert np.abs(after[far_y, far_x] - before[far_y, far_x]).max() <= 2


def test_tracebacks_are_found_less_blender_s_own():
    ours = ("Traceback (most recent call last):\n  File \"x.py\", line 1, in <module>\n"
            "    raise ValueError('ours')\nValueError: ours")
    foreign = ("Traceback (most recent call last):\n  File \"bl_pkg/__init__.py\", line 9, in register\n"
               "    import cattrs\nModuleNotFoundError: No module named 'cattrs'")
    output = f"Blender 5.2.2 LTS\n{foreign}\nread prefs\n{ours}\nBlender quit\n"
    assert blender_runner.tracebacks(output) == [ours]
    assert blender_runner.tracebacks(f"start\n{foreign}\nend\n") == []
