"""The GLSL of gpu_shaders/ stays within what Blender cross-compiles to
Vulkan (SPIR-V) and Metal (MSL): every variant's stages, as
slim_addon/gpu/contract.py hands them to GPUShaderCreateInfo, declare no
interface of their own (no #version, layout, uniform, in/out globals: the
create-info does that), use none of the GL-only or Vulkan-only built-ins,
keep stage built-ins in their stage, and a fragment stage that writes
gl_FragDepth is exactly one whose spec declares depth_write (Vulkan and
Metal need it declared). See docs/BACKENDS.md."""

import itertools
import re

import pytest

from slim_addon.gpu import contract

# Constructs that compile on OpenGL only, or bypass the create-info (which
# is what Blender translates for each backend), with the reason.
FORBIDDEN = {
    r"^\s*#\s*version\b": "the create-info sets the GLSL version per backend",
    r"^\s*#\s*extension\b": "extensions are the backend's business",
    r"\blayout\s*\(": "bindings and locations come from the create-info",
    r"^\s*uniform\b": "uniforms come from the create-info (uniform_buf, sampler)",
    r"^\s*(in|out|varying|attribute)\s+\w+\s+\w+\s*;": "stage interfaces come from the create-info",
    r"\bprecision\s+(lowp|mediump|highp)\b": "GLSL ES only",
    r"\bgl_FragColor\b|\bgl_FragData\b": "GLSL 1.x outputs: use the create-info's fragment_out",
    r"\btexture(1D|2D|3D|Cube)(Lod|Proj)?\s*\(": "GLSL 1.x samplers: use texture or texelFetch",
    r"\bgl_(VertexIndex|InstanceIndex)\b": "Vulkan GLSL names: Blender maps gl_VertexID and gl_InstanceID",
    r"\bgl_(ModelView|Projection|Normal)\w*Matrix\b": "compatibility-profile matrices",
}
VERTEX_ONLY = re.compile(r"\bgl_(Position|InstanceID|VertexID)\b")
FRAGMENT_ONLY = re.compile(r"\bgl_(FragDepth|FragCoord)\b|\bdiscard\b")


def all_specs():
    for pass_id, degree, cull, oriented, raster in itertools.product((1, 2), (1, 2, 3), (False, True),
                                                                      (False, True), (False, True)):
        for packed in range(degree, 4):
            yield contract.node_shader_spec(pass_id, degree, cull, oriented, raster_only=raster,
                                            packed_degree=packed)
    yield contract.PASS3_SPEC
    yield contract.COMPOSITE_SPEC


SPECS = sorted(set(all_specs()), key=lambda spec: spec.name)


def preprocess(source: str, defines: dict) -> str:
    """The lines the GLSL preprocessor keeps under `defines`: #if EXPR with
    integer defines and comparisons, #ifdef/#ifndef, #elif, #else, #endif
    (what gpu_shaders/ uses); comments removed first."""
    source = re.sub(r"/\*.*?\*/", " ", source, flags=re.S)
    source = re.sub(r"//[^\n]*", "", source)
    kept, stack = [], []  # stack of (this branch active, some branch taken)

    def value(expression: str) -> bool:
        expression = re.sub(r"defined\s*\(?\s*(\w+)\s*\)?", lambda m: "1" if m.group(1) in defines else "0",
                            expression)
        expression = re.sub(r"\b[A-Za-z_]\w*\b", lambda m: str(defines.get(m.group(0), 0)), expression)
        expression = expression.replace("&&", " and ").replace("||", " or ").replace("!", " not ")
        expression = expression.replace(" not =", "!=")
        return bool(eval(expression, {"__builtins__": {}}))  # digits and operators only by now

    for line in source.splitlines():
        directive = re.match(r"\s*#\s*(\w+)\s*(.*)", line)
        outer = all(active for active, _ in stack)
        if directive and directive.group(1) in ("if", "ifdef", "ifndef", "elif", "else", "endif"):
            word, rest = directive.groups()
            if word in ("if", "ifdef", "ifndef"):
                on = {"if": lambda: value(rest), "ifdef": lambda: rest.strip() in defines,
                      "ifndef": lambda: rest.strip() not in defines}[word]() if outer else False
                stack.append((on, on))
            elif word == "elif":
                _, taken = stack.pop()
                outer = all(active for active, _ in stack)
                on = outer and not taken and value(rest)
                stack.append((on, taken or on))
            elif word == "else":
                _, taken = stack.pop()
                stack.append((not taken, True))
            else:
                stack.pop()
            continue
        if outer:
            kept.append(line)
    assert not stack, "unbalanced #if"
    return "\n".join(kept)


def stages(spec):
    defines = {key: int(value) if re.fullmatch(r"-?\d+", value) else value for key, value in spec.all_defines()}
    vertex, fragment = contract.stage_sources(spec)
    return preprocess(vertex, defines), preprocess(fragment, defines)


def test_preprocess_follows_the_defines():
    source = "#if A >= 2\na2\n#elif A == 1\na1\n#else\na0\n#endif\n#ifdef B\nb\n#endif\n/* gl_FragDepth */ x\n"
    assert preprocess(source, {"A": 2}).split() == ["a2", "x"]
    assert preprocess(source, {"A": 1, "B": 1}).split() == ["a1", "b", "x"]
    assert preprocess(source, {"A": 0}).split() == ["a0", "x"]


def problems(spec) -> list[str]:
    """What in `spec`'s preprocessed stages Vulkan or Metal would not take."""
    found = []
    vertex, fragment = stages(spec)
    for stage, source in (("vertex", vertex), ("fragment", fragment)):
        for pattern, reason in FORBIDDEN.items():
            match = re.search(pattern, source, flags=re.M)
            if match:
                found.append(f"{spec.name} {stage}: {match.group(0).strip()!r}: {reason}")
    if FRAGMENT_ONLY.search(vertex):
        found.append(f"{spec.name}: a fragment built-in in the vertex stage")
    if VERTEX_ONLY.search(fragment):
        found.append(f"{spec.name}: a vertex built-in in the fragment stage")
    writes = re.search(r"\bgl_FragDepth\s*=", fragment) is not None
    if writes != spec.writes_depth:
        found.append(f"{spec.name}: the fragment stage {'writes' if writes else 'does not write'} gl_FragDepth "
                     f"but the spec says writes_depth={spec.writes_depth} (depth_write must be declared)")
    return found


def test_every_variant_is_portable():
    assert len(SPECS) > 90  # every pass, degree, packing, cull and orientation variant
    assert [problem for spec in SPECS for problem in problems(spec)] == []


def test_the_checks_catch_gl_only_code(monkeypatch):
    """A composite stage with a GL-style output and an undeclared depth write is refused."""
    sources = {"slim_screen_vert.glsl": "void main()\n{\n  gl_Position = vec4(0.0);\n}\n",
               "slim_composite_frag.glsl": "layout(location = 0) out vec4 c;\nvoid main()\n{\n"
                                           "  gl_FragColor = vec4(1.0);\n  gl_FragDepth = 0.5;\n}\n"}
    monkeypatch.setattr(contract, "read_shader_file", sources.__getitem__)
    undeclared = contract.ShaderSpec("bad", ("slim_screen_vert.glsl",), ("slim_composite_frag.glsl",))
    found = problems(undeclared)
    assert any("layout" in p for p in found) and any("gl_FragColor" in p for p in found)
    assert any("writes gl_FragDepth but the spec says writes_depth=False" in p for p in found)
