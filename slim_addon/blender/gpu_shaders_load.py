"""GLSL files of gpu_shaders/ turned into GPU shaders via GPUShaderCreateInfo.

Only `gpu.shader.create_from_info` is used (no `GPUShader(vert, frag)`, which
is gone in 5.0 and fails on Metal/Vulkan), no geometry shaders and no push
constants: per-frame data comes from one uniform buffer.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..core.errors import SlimError

# The extension root holds gpu_shaders/ next to slim_addon/.
SHADER_DIR = Path(__file__).resolve().parents[2] / "gpu_shaders"


@dataclass(frozen=True)
class ShaderSpec:
    """Everything one shader variant is built from (hashable: a cache key)."""

    name: str
    vertex_files: tuple[str, ...]
    fragment_files: tuple[str, ...]
    defines: tuple[tuple[str, str], ...] = ()
    vertex_inputs: tuple[tuple[str, str], ...] = (("VEC2", "corner"),)
    samplers: tuple[tuple[str, str], ...] = ()  # (type, name), slot = position
    varyings: tuple[tuple[str, str, str], ...] = ()  # (qualifier 'flat'|'smooth', type, name)
    outputs: tuple[tuple[str, str], ...] = ()  # (type, name), slot = position
    writes_depth: bool = False
    uniform_struct_file: str = "slim_frame_types.glsl"
    uniform_struct: str = "SlimFrame"
    uniform_name: str = "frame"


@lru_cache(maxsize=None)
def read_shader_file(name: str) -> str:
    path = SHADER_DIR / name
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SlimError(f"cannot read GPU shader {path}: {exc.strerror}") from None


def create_shader(spec: ShaderSpec):
    """Compile one variant; raises SlimError with Blender's message on failure."""
    import gpu

    info = gpu.types.GPUShaderCreateInfo()
    for key, value in spec.defines:
        info.define(key, value)
    info.typedef_source(read_shader_file(spec.uniform_struct_file))
    info.uniform_buf(0, spec.uniform_struct, spec.uniform_name)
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
    info.vertex_source("".join(read_shader_file(f) for f in spec.vertex_files))
    info.fragment_source("".join(read_shader_file(f) for f in spec.fragment_files))
    try:
        return gpu.shader.create_from_info(info)
    except Exception as exc:  # Blender raises a bare Exception on compile errors
        raise SlimError(f"GPU shader {spec.name} failed to compile: {exc}") from None
