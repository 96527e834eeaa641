"""Stage "gpu": the GPU passes (through `Env.gpu_render`) against the
float64 reference on the render scenes."""

from __future__ import annotations

from dataclasses import replace

from .base import (GPU_BOUND, GPU_DEPTH_FRACTION, GPU_NORMAL_FRACTION, Bound, Check, Env, Measurement,
                   StabilityCase)
from .metrics import compare_buffers
from .scenes import SceneFn, _reference, _scene
# A GPU case whose right picture may be empty (everything culled, or
# weights float32 rounds to 0) would pass on a GPU that draws nothing: such
# a case also draws its control scene (the same setup with one parameter
# changed so that the picture is full) and must meet the GPU targets there.
CONTROL_CHECKS = (Check("control_covered", ">=", 500), Check("control_depth_ok", ">=", GPU_DEPTH_FRACTION),
                  Check("control_normal_ok", ">=", GPU_NORMAL_FRACTION))


def gpu_render_case(name: str, description: str, bound: Bound, build: SceneFn,
                    control: tuple[str, SceneFn] | None = None) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        scene = _scene(env, name, build)
        got = env.gpu_render(scene.model, scene.camera, scene.options)
        ref = _reference(env, name, scene)
        m = compare_buffers(got, ref, scene.model.diagonal() if bound.diagonal else scene.length, bound)
        if control is not None:
            key = f"control: {control[0]}"
            c_scene = _scene(env, key, control[1])
            c = compare_buffers(env.gpu_render(c_scene.model, c_scene.camera, c_scene.options),
                                _reference(env, key, c_scene), c_scene.model.diagonal(), GPU_BOUND)
            m.extra.update(control_covered=c.covered, control_depth_ok=c.depth_ok, control_normal_ok=c.normal_ok)
        return m

    if control is not None:
        bound = replace(bound, checks=bound.checks + CONTROL_CHECKS)
        description += f"; control: {control[0]}"
    return StabilityCase(name, "gpu", description, bound, measure)
