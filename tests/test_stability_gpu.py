"""Issue 8, GPU passes: the stiff and extreme scenes of slim_verify/stability
drawn by the GPU renderer (bpy 5.0.1 in process, Mesa llvmpipe here) and
compared with the float64 reference: depth within 1e-4 of the diagonal
(plus one float32 ulp of the stored depth) on >= 99.5 % of the covered
pixels, normals within 1 degree on >= 99 %, no NaN."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from slim_addon.cli.cmd_stability import gpu_env  # noqa: E402
from slim_addon.core.render import raycast
from slim_verify import stability  # noqa: E402
from slim_addon.core.render.camera import Camera  # noqa: E402


@pytest.fixture(scope="module")
def env():
    e = gpu_env()
    assert e.gpu_render is not None, "bpy imported but no GPU renderer"
    return e


@pytest.mark.parametrize("case", stability.cases(["gpu"]), ids=lambda c: c.name)
def test_case_meets_the_gpu_bounds(env, case):
    result = stability.run_case(case, env)
    assert result.passed, f"{case.name}: {result.failures} ({result.measurement})"


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_far_eye_keeps_float32_precision(env, projection):
    # Rays used to start at the eye: a 0.1-unit model 500 units away (an
    # orthographic viewport's eye sits clip_end / 2 back) had depth errors
    # of 6.5e-4 of its diagonal and normals off by 0.16 degrees.
    model, _ = stability.sphere_at(scale=0.1)
    d = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
    cam = Camera(projection, eye=tuple(500.0 * d), target=(0.0, 0.0, 0.0), fov_y_deg=0.025, ortho_height=0.23,
                 near=1.0, far=1e4, width=48, height=48)
    got = env.gpu_render(model, cam, stability.RenderOptions())
    ref = raycast.render(model, cam, dtype=np.float64)
    m = stability.compare_buffers(got, ref, model.diagonal(), stability.GPU_BOUND)
    assert m.covered > 1000 and m.nan_count == 0
    assert m.depth_worst < 2e-5 and m.normal_worst < 0.01, m
