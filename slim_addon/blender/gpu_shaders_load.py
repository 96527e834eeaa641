"""GLSL files of gpu_shaders/ turned into GPU shaders via GPUShaderCreateInfo.

Only `gpu.shader.create_from_info` is used (no `GPUShader(vert, frag)`, which
is gone in 5.0 and fails on Metal/Vulkan), no geometry shaders and no push
constants: per-frame data comes from one uniform buffer. What a variant is
built from (the generated uniform struct, the defines, its inputs and
outputs) is the contract of slim_addon/gpu/contract.py; this module only
hands it to Blender.
"""

from __future__ import annotations

from ..core.errors import SlimError
from ..gpu.contract import FRAME_BLOCK, FRAME_STRUCT, ShaderSpec, frame_struct_source, stage_sources


def create_shader(spec: ShaderSpec):
    """Compile one variant; raises SlimError with Blender's message on failure."""
    import gpu

    info = gpu.types.GPUShaderCreateInfo()
    for key, value in spec.all_defines():
        info.define(key, value)
    info.typedef_source(frame_struct_source())
    info.uniform_buf(0, FRAME_STRUCT, FRAME_BLOCK)
    for kind, name in spec.push_constants:
        info.push_constant(kind, name)
    for slot, (kind, name) in enumerate(spec.samplers):
        info.sampler(slot, kind, name)
    for slot, (kind, name) in enumerate(spec.vertex_inputs):
        info.vertex_in(slot, kind, name)
    if spec.varyings:
        iface = gpu.types.GPUStageInterfaceInfo(f"{spec.name}_iface")
        for qualifier, kind, name in spec.varyings:
            getattr(iface, qualifier)(kind, name)
        info.vertex_out(iface)
    for slot, (kind, name) in enumerate(spec.outputs):
        info.fragment_out(slot, kind, name)
    if spec.writes_depth and hasattr(info, "depth_write"):
        # 4.5+ only; on OpenGL gl_FragDepth is honoured without it.
        info.depth_write("ANY")
    vertex, fragment = stage_sources(spec)
    info.vertex_source(vertex)
    info.fragment_source(fragment)
    try:
        return gpu.shader.create_from_info(info)
    except Exception as exc:  # Blender raises a bare Exception on compile errors
        raise SlimError(f"GPU shader {spec.name} failed to compile: {exc}") from None
