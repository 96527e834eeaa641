"""The numpy <-> GLSL contract (slim_addon/gpu/contract.py) against the GLSL
text of gpu_shaders/, without a GPU: the generated uniform struct, the
defines each variant uses, the node texels the vertex shader reads (decoded
from a packed model with the shader's own addressing), the constants the
shaders share with the CPU side, and the names twins share."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest

from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import MONOMIAL_NAMES, N_COEFFS
from slim_addon.core.render import intersect, screen_bounds, shading
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.options import CUBIC_ITERATIONS, KAPPA
from slim_addon.gpu import contract
from slim_addon.gpu.frame import frame_geometry, frame_uniforms
from slim_addon.gpu.node_textures import pack_nodes

GLSL_FILES = sorted(contract.SHADER_DIR.glob("*.glsl"))


def all_specs() -> list[contract.ShaderSpec]:
    specs = [contract.node_shader_spec(pass_id, degree, cull, oriented, raster)
             for pass_id, degree, cull, oriented, raster in itertools.product((1, 2), (1, 2, 3), (False, True),
                                                                              (False, True), (False, True))]
    return specs + [contract.PASS3_SPEC, contract.COMPOSITE_SPEC]


def strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", re.sub(r"/\*.*?\*/", " ", text, flags=re.S))


def preprocess(text: str, defines: dict[str, str]) -> str:
    """The lines the compiler sees under `defines`: #if / #else / #endif on
    the forms the shaders use (NAME, !NAME, NAME == N, NAME >= N)."""
    out, stack = [], []
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("#if"):
            stack.append(_condition(stripped[3:].strip(), defines))
        elif stripped.startswith("#else"):
            stack[-1] = not stack[-1]
        elif stripped.startswith("#endif"):
            stack.pop()
        elif all(stack):
            out.append(line)
    assert not stack, "unbalanced #if"
    return "\n".join(out)


def _condition(expr: str, defines: dict[str, str]) -> bool:
    m = re.fullmatch(r"(!?)\s*(\w+)\s*(?:(==|>=)\s*(\d+))?", expr)
    assert m, f"unsupported #if {expr!r}"
    negate, name, op, number = m.groups()
    value = int(defines[name])
    result = value != 0 if op is None else (value == int(number) if op == "==" else value >= int(number))
    return result != bool(negate)


# ----------------------------------------------------------- uniform block
def test_generated_struct_is_the_frame_rows():
    struct = contract.frame_struct_source()
    members = re.findall(r"^\s*vec4 (\w+);", struct, flags=re.M)
    assert members == list(contract.FRAME_FIELDS)
    assert re.search(rf"struct {contract.FRAME_STRUCT}\s*{{", struct)
    model = SlimModel(np.zeros((1, 3)), np.ones(1), [1], np.eye(1, 20, 1))
    packed = pack_nodes(model)
    cam = Camera.framing((0, 0, 0), 1.0, 16, 16)
    geom = frame_geometry(cam.view_matrix(), cam.projection_matrix(), packed.anchor)
    block = frame_uniforms(geom, 16, 16, packed.box_lo, packed.box_hi, packed.nodes_per_row, 1, 1)
    # std140: every member a vec4, 16 bytes, no padding.
    assert block.shape == (len(members), 4) and block.nbytes == 16 * len(members)
    assert block[contract.FRAME_FIELDS.index("counts"), 2] == np.float32(KAPPA)


def test_no_shader_declares_the_block_itself():
    for path in GLSL_FILES:
        text = strip_comments(path.read_text())
        assert not re.search(rf"\bstruct\s+{contract.FRAME_STRUCT}\b", text), path.name


def test_shaders_read_only_members_of_the_block_and_every_member_is_read():
    read = set()
    for path in GLSL_FILES:
        names = set(re.findall(rf"\b{contract.FRAME_BLOCK}\.(\w+)", strip_comments(path.read_text())))
        unknown = names - set(contract.FRAME_FIELDS)
        assert not unknown, f"{path.name} reads {sorted(unknown)}, not in contract.FRAME_MEMBERS"
        read |= names
    assert read == set(contract.FRAME_FIELDS), f"never read: {sorted(set(contract.FRAME_FIELDS) - read)}"


# ------------------------------------------------------------------ defines
@pytest.mark.parametrize("spec", all_specs(), ids=lambda s: s.name + ("_c" if ("SLIM_CULL", "1") in s.defines else ""))
def test_every_define_a_variant_uses_is_provided(spec):
    provided = dict(spec.all_defines())
    assert len(provided) == len(spec.all_defines()), "a define given twice"
    for source in contract.stage_sources(spec):
        used = set(re.findall(r"\bSLIM_[A-Z0-9_]+\b", strip_comments(source)))
        missing = used - set(provided)
        assert not missing, f"{spec.name} uses {sorted(missing)}, which contract.py does not define"
        # Every #if the compiler meets can be evaluated with these defines.
        preprocess(strip_comments(source), provided)


def test_every_provided_define_is_used_and_none_is_written_in_glsl():
    used = set()
    for path in GLSL_FILES:
        text = strip_comments(path.read_text())
        assert "#define" not in text, f"{path.name}: constants come from contract.py, not #define"
        used |= set(re.findall(r"\bSLIM_[A-Z0-9_]+\b", text))
    provided = {name for spec in all_specs() for name, _ in spec.all_defines()}
    assert provided <= used, f"defined but never used: {sorted(provided - used)}"


def test_glsl_literals_are_valid_and_exact():
    for value in (40.0, 0.15, -0.37139067635410367, 1e-05, 3.0):
        text = contract.glsl_float(value)
        assert re.fullmatch(r"-?\d+\.\d*(e-?\d+)?|-?\d+e-?\d+", text) and float(text) == value
    with pytest.raises(ValueError):
        contract.glsl_float(float("nan"))


# ---------------------------------------------------- constants the CPU owns
NUMBER = re.compile(r"(?<![\w.])(\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![\w.])")
# Values too common to attribute to one owner (halves, unit, small factors).
STRUCTURAL = {0.0, 0.5, 1.0, 2.0, 3.0, 4.0}


def owned_values() -> dict[str, float]:
    values = {"KEY_STRENGTH": shading.KEY_STRENGTH, "FILL_STRENGTH": shading.FILL_STRENGTH,
              "AMBIENT": shading.AMBIENT, "SPECULAR_STRENGTH": shading.SPECULAR_STRENGTH,
              "SHININESS": shading.SHININESS, "CUBIC_ITERATIONS": CUBIC_ITERATIONS,
              "QUADS_PER_INSTANCE": contract.QUADS_PER_INSTANCE, "KAPPA": KAPPA}
    for name, vec in (("KEY_LIGHT", shading.KEY_LIGHT), ("FILL_LIGHT", shading.FILL_LIGHT),
                      ("KEY_LIGHT_TOWARDS", shading.KEY_LIGHT_TOWARDS),
                      ("FILL_LIGHT_TOWARDS", shading.FILL_LIGHT_TOWARDS)):
        for i, v in enumerate(vec):
            values[f"{name}[{i}]"] = abs(float(v))
    values["|KEY_LIGHT_TOWARDS|^2"] = float(np.dot(shading.KEY_LIGHT_TOWARDS, shading.KEY_LIGHT_TOWARDS))
    values["|FILL_LIGHT_TOWARDS|^2"] = float(np.dot(shading.FILL_LIGHT_TOWARDS, shading.FILL_LIGHT_TOWARDS))
    return {k: v for k, v in values.items() if v not in STRUCTURAL}


def test_no_shader_spells_out_a_number_the_cpu_side_owns():
    owned = owned_values()
    for path in GLSL_FILES:
        for m in NUMBER.finditer(strip_comments(path.read_text())):
            value = float(m.group(0))
            clash = [k for k, v in owned.items() if np.isclose(value, v, rtol=1e-6, atol=0)]
            assert not clash, f"{path.name}: bare {m.group(0)} is {clash} (pass it from contract.py)"


def test_shading_shader_holds_no_tuning_numbers():
    text = strip_comments((contract.SHADER_DIR / "slim_pass3_frag.glsl").read_text())
    numbers = {float(m.group(0)) for m in NUMBER.finditer(text)}
    assert numbers <= STRUCTURAL, sorted(numbers - STRUCTURAL)


def test_injected_constants_are_the_cpu_values():
    defines = dict(contract.shared_defines())
    assert int(defines["SLIM_CUBIC_ITERATIONS"]) == CUBIC_ITERATIONS
    # The reference's Newton budget is the same name and value.
    assert intersect.bracketed_newton.__defaults__[-1] == CUBIC_ITERATIONS
    light = [float(x) for x in re.findall(r"[-\d.e]+", defines["SLIM_KEY_LIGHT"][4:])]
    np.testing.assert_array_equal(light, shading.KEY_LIGHT)
    assert float(defines["SLIM_SHININESS"]) == shading.SHININESS
    assert int(defines["SLIM_SHADING_NORMAL"]) == frame_shading_code("normal")


def frame_shading_code(mode: str) -> int:
    model = SlimModel(np.zeros((1, 3)), np.ones(1), [1], np.eye(1, 20, 1))
    packed = pack_nodes(model)
    cam = Camera.framing((0, 0, 0), 1.0, 8, 8)
    geom = frame_geometry(cam.view_matrix(), cam.projection_matrix(), packed.anchor)
    block = frame_uniforms(geom, 8, 8, packed.box_lo, packed.box_hi, 1, 1, 1, shading=mode)
    return int(block[contract.FRAME_FIELDS.index("shading"), 0])


# -------------------------------------------------------------- node texels
TEXEL_READ = re.compile(r"node_texel\(base,\s*(\w+)\)\s*;\s*/\*([^*]*)\*/")


def vertex_texel_reads(max_degree: int) -> list[tuple[str, str]]:
    """(texel define, channel comment) of every node_texel call the vertex
    shader compiles at this degree."""
    spec = contract.node_shader_spec(1, max_degree, True, True)
    text = preprocess(contract.stage_sources(spec)[0], dict(spec.all_defines()))
    calls = re.findall(r"node_texel\(base,[^)]*\)", strip_comments(text))
    reads = TEXEL_READ.findall(text)
    assert len(reads) == len(calls), "every node_texel read names its texel and says what it holds"
    return [(name, " ".join(comment.split())) for name, comment in reads]


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_vertex_shader_reads_each_texel_of_the_stride_once_by_name(degree):
    reads = vertex_texel_reads(degree)
    names = [name for name, _ in reads]
    want = [f"SLIM_TEXEL_{name}" for name, _ in contract.NODE_TEXELS[:contract.STRIDE_FOR_DEGREE[degree]]]
    assert sorted(names) == sorted(want), (names, want)
    for name, comment in reads:
        channels = dict(contract.NODE_TEXELS)[name.removeprefix("SLIM_TEXEL_")]
        if name != "SLIM_TEXEL_SPHERE":
            assert comment == " ".join(channels), f"{name} holds {channels}, the shader says {comment!r}"


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_packed_texels_decode_with_the_shaders_addressing(degree):
    rng = np.random.default_rng(degree)
    n = 37
    coeffs = np.zeros((n, 20))
    coeffs[:, :N_COEFFS[degree]] = rng.uniform(0.5, 2.0, (n, N_COEFFS[degree])) * rng.choice([-1, 1], (n, 1))
    model = SlimModel(rng.normal(size=(n, 3)) + 50.0, rng.uniform(0.1, 1.0, n), np.full(n, degree), coeffs)
    packed = pack_nodes(model)
    stride = contract.STRIDE_FOR_DEGREE[degree]
    assert packed.stride == stride
    data = packed.data.astype(np.float64)
    scale = np.abs(coeffs).max(axis=1)
    defines = dict(contract.shared_defines())
    for node in range(n):
        # slim_node_vert.glsl: base = ((node % per_row) * SLIM_STRIDE, node / per_row)
        row, col = node // packed.nodes_per_row, (node % packed.nodes_per_row) * stride

        def texel(name):
            return data[row, col + int(defines[f"SLIM_TEXEL_{name}"])]

        sphere = texel("SPHERE")
        np.testing.assert_allclose(sphere[:3] + packed.anchor, model.centers[node], rtol=1e-6)
        assert sphere[3] == pytest.approx(model.radii[node], rel=1e-6)
        for name, monomials in contract.COEFF_TEXELS:
            if contract.TEXEL_INDEX[name] >= stride:
                continue
            for channel, monomial in enumerate(monomials):
                k = MONOMIAL_NAMES.index(monomial)
                assert texel(name)[channel] == pytest.approx(coeffs[node, k] / scale[node], rel=1e-6), monomial
                assert contract.texel_of_monomial(monomial) == (contract.TEXEL_INDEX[name], channel)


# -------------------------------------------------------------------- twins
def test_twins_carry_the_same_name_in_both_languages():
    node_vert = strip_comments((contract.SHADER_DIR / "slim_node_vert.glsl").read_text())
    local = strip_comments((contract.SHADER_DIR / "slim_intersect.glsl").read_text())
    assert re.search(r"\bbool sphere_ndc_bounds\(", node_vert) and callable(screen_bounds.sphere_ndc_bounds)
    assert re.search(r"\bvoid intersect_local\(", local) and callable(intersect.intersect_local)
    assert re.search(r"\bfloat bracketed_newton\(", local) and callable(intersect.bracketed_newton)
    for old in ("node_rect", "accepted_roots", "SLIM_NEWTON_ITERATIONS"):
        assert all(old not in path.read_text() for path in GLSL_FILES), old
