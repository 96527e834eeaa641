"""The Blender version matrix in `blender -b`: on each binary and GPU backend
(trixie's 4.3 with OpenGL; sid's 5.2 LTS with OpenGL and with Vulkan
through Mesa's lavapipe) the built extension installs and enables, the torus
sample imports and slim.render_preview renders it as the CPU reference sees
it; Vulkan gives the same preview as OpenGL; and the depth conventions our
shaders rely on hold (see docs/BACKENDS.md). One lane alone:
`-k blender52-vulkan`; every Vulkan test: `-m vulkan`."""

import numpy as np
import pytest

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

SCRIPT = REPO / "tests" / "blender_scripts" / "version_lane.py"
LANES = blender_runner.binary_lane_params(backends=True)
_runs = {}


def lane_report(lane, extension_zip, tmp_path_factory):
    """One `blender -b` run per lane, shared by this module's tests."""
    if lane not in _runs:
        version, backend = lane
        reason = blender_runner.chroot_missing_reason(version)
        if reason:
            pytest.skip(reason)
        out = tmp_path_factory.mktemp(f"lane_{version}_{backend}")
        run = blender_runner.run_blender(SCRIPT, extension_zip, out_dir=out, binds=[extension_zip.parent],
                                         blender=version, gpu_backend=backend).check()
        _runs[lane] = run.json(), out, run.stdout + run.stderr
    return _runs[lane]


@pytest.fixture(params=LANES)
def lane(request, extension_zip, tmp_path_factory):
    report, out, output = lane_report(request.param, extension_zip, tmp_path_factory)
    return request.param, report, out, output


def cpu_reference():
    from slim_addon.core.formats import model_io
    from slim_addon.core.render import raycast
    from slim_addon.core.render.camera import Camera

    camera = Camera("perspective", (2.5, -3.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 35.0, 3.5,
                    near=0.5, far=20.0, width=160, height=120)
    return raycast.render(model_io.load_model(REPO / "sample_models" / "torus.slim"), camera)["mask"]


def read_preview(out):
    from slim_addon.core.formats.image import read_png

    return read_png(out / "preview.png")


def test_runs_on_that_version_and_backend(lane):
    (version, backend), report, _, output = lane
    assert report["blender"].startswith(version)
    assert report["gpu"]["backend"] == backend.upper(), report["gpu"]
    assert blender_runner.tracebacks(output) == [], output[-3000:]


def test_extension_installs_and_enables(lane):
    _, report, _, _ = lane
    install = report["install"]
    assert install["result"] == ["FINISHED"] and install["enabled"] and install["register_ran"]
    assert "render_preview" in install["operators"]


def test_render_preview_matches_the_cpu_reference(lane):
    _, report, out, _ = lane
    preview = report["preview"]
    assert preview["torus"] == ["torus", 1017]
    assert preview["result"] == ["FINISHED"] and preview["written"], preview["message"]
    image = read_preview(out)
    assert image.shape == (120, 160, 4)
    gpu_mask, cpu_mask = image[..., 3] > 127, cpu_reference()
    iou = (gpu_mask & cpu_mask).sum() / (gpu_mask | cpu_mask).sum()
    assert gpu_mask.sum() > 2000 and iou > 0.98
    assert len(np.unique(image[gpu_mask][:, 0])) > 40  # shaded, not flat


def test_depth_conventions(lane):
    """What the backend does with our depth: the vertex stage's clip z in
    OpenGL's -1..1 lands at 0.5 * z + 0.5 in the depth buffer (Blender remaps
    it for Vulkan), and gl_FragDepth is stored as written, in 0..1."""
    _, report, _, _ = lane
    depth = report["depth"]
    assert depth["vertex_z0"] == pytest.approx(0.5, abs=1e-6)
    assert depth["vertex_z05"] == pytest.approx(0.75, abs=1e-6)
    assert depth["frag_depth_undeclared"] == pytest.approx(0.25, abs=1e-6)
    if depth["has_depth_write"]:
        assert depth["frag_depth_declared"] == pytest.approx(0.25, abs=1e-6)


@pytest.mark.parametrize("version", [pytest.param("5.2", id="blender52-vulkan", marks=[
    pytest.mark.vulkan, pytest.mark.blender52, pytest.mark.blender_binary])])
def test_vulkan_preview_equals_opengl(extension_zip, tmp_path_factory, version):
    """The same file rendered on both backends of 5.2: the same pixels
    covered and the colour within 1/255."""
    images = {}
    for backend in ("opengl", "vulkan"):
        _, out, _ = lane_report((version, backend), extension_zip, tmp_path_factory)
        images[backend] = read_preview(out).astype(int)
    gl, vk = images["opengl"], images["vulkan"]
    assert ((gl[..., 3] > 127) ^ (vk[..., 3] > 127)).sum() == 0
    covered = gl[..., 3] > 127
    assert np.abs(gl[covered] - vk[covered]).max() <= 1


def test_manifest_declares_the_tested_range():
    """blender_version_min is the oldest Blender a lane runs, and the
    (exclusive) blender_version_max the minor release after the newest, so
    the declared range is exactly what the tests cover."""
    import tomllib

    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    tested = sorted({tuple(map(int, prefix.split("."))) for _, prefix in blender_runner.BPY_VENVS.values()}
                    | {tuple(map(int, version.split("."))) for version in blender_runner.BINARIES})
    oldest, newest = tested[0], tested[-1]
    assert manifest["blender_version_min"] == f"{oldest[0]}.{oldest[1]}.0"
    assert manifest["blender_version_max"] == f"{newest[0]}.{newest[1] + 1}.0"
