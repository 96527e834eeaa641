"""Blender's Studio lighting (core/render/solid_light.py): the vectorized
shade_solid against a scalar transcription of Workbench's
get_world_lighting (workbench_world_light_lib.glsl, Blender 4.x) written
here statement by statement, on random normals, eyes, lights and materials;
the reciprocal estimate's bits; the studio light's unused lights; the
options' refusals. The GPU twin (slim_pass3_frag.glsl) is compared with
the CPU reference in tests/test_gpu_cases.py ("solid" cases)."""

import math
import struct

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.render.options import RenderOptions
from slim_addon.core.render.solid_light import (BLENDER_DEFAULT_LIGHTS as DEFAULT_LIGHTS, SolidLighting, default_lighting,
                                                fast_reciprocal, shade_solid, world_lighting_rotation)

def f32_rcp(x: float) -> float:
    bits = struct.unpack("<i", struct.pack("<f", x))[0]
    return struct.unpack("<f", struct.pack("<i", 0x7EEF370B - bits))[0]


def world_lighting_scalar(base, roughness, metallic, N, I, L):
    """get_world_lighting, one pixel, as the GLSL reads (vec4 lanes as loops)."""
    dot = lambda a, b: sum(x * y for x, y in zip(a, b))
    clamp = lambda x, lo, hi: min(max(x, lo), hi)
    wrap = list(L.smooth)
    if L.use_specular:
        diffuse_color = [c * (1 - metallic) for c in base]  # mix(base, 0, metallic)
        specular_color = [0.05 * (1 - metallic) + c * metallic for c in base]  # mix(0.05, base, metallic)
    else:
        diffuse_color, specular_color = list(base), [0.0, 0.0, 0.0]
    specular_light = list(L.ambient)
    diffuse_light = list(L.ambient)
    if L.use_specular:
        nI = dot(N, I)
        R = [2 * nI * n - i for n, i in zip(N, I)]  # -reflect(I, N)
        spec_light = []
        for k in range(4):
            Lk = L.directions[k]
            wrapped_NL = dot(Lk, R)
            h = [a + b for a, b in zip(Lk, I)]
            hn = math.sqrt(dot(h, h))
            spec_angle = clamp(dot([x / hn for x in h], N), 0.0, 1.0)
            NL = clamp(dot(Lk, N), 0.0, 1.0)
            gloss = (1 - roughness) * (1 - wrap[k])
            shininess = 2 ** (10 * gloss + 1)
            blinn = spec_angle ** shininess * NL * (shininess * 0.125 + 1)
            w = wrap[k] + (1 - wrap[k]) * roughness  # mix(wrap, 1, roughness)
            env = clamp((wrapped_NL + w) * f32_rcp((w + 1) * (w + 1)), 0.0, 1.0)
            spec_light.append(blinn + (env - blinn) * wrap[k] * wrap[k])
        for k in range(4):
            specular_light = [s + spec_light[k] * c for s, c in zip(specular_light, L.specular[k])]
        NV = clamp(dot(N, I), 0.0, 1.0)
        fresnel = 2 ** (-8.35 * NV) * (1 - roughness)
        specular_color = [c + (1 - c) * fresnel for c in specular_color]  # mix(spec, 1, fresnel)
    specular_light = [s * c for s, c in zip(specular_light, specular_color)]
    for k in range(4):
        nl = dot(L.directions[k], N)
        d = clamp((nl + wrap[k]) * f32_rcp((wrap[k] + 1) * (wrap[k] + 1)), 0.0, 1.0)
        diffuse_light = [s + d * c for s, c in zip(diffuse_light, L.diffuse[k])]
    spec_energy = sum(specular_color) * 0.33333
    return [dl * dc * (1 - spec_energy) + sl for dl, dc, sl in zip(diffuse_light, diffuse_color, specular_light)]


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("seed, use_specular", [(0, True), (1, True), (2, False)])
def test_vectorized_equals_the_transcription(seed, use_specular):
    rng = np.random.default_rng(seed)
    lighting = SolidLighting(unit(rng.normal(size=(4, 3))), rng.uniform(0, 0.6, (4, 3)), rng.uniform(0, 0.6, (4, 3)),
                             rng.uniform(0, 1, 4), rng.uniform(0, 0.1, 3), use_specular,
                             roughness=float(rng.uniform()), metallic=float(rng.uniform()))
    n = unit(rng.normal(size=(200, 3)))
    eye = unit(rng.normal(size=(200, 3)) * [0.3, 0.3, 1.0] + [0, 0, 1.5])
    base = rng.uniform(0, 1, (200, 3))
    got = shade_solid(n, eye, base, lighting)
    for k in range(len(n)):
        # two-sided: the transcription gets the normal already facing the eye
        nk = n[k] if n[k] @ eye[k] >= 0 else -n[k]
        want = world_lighting_scalar(base[k], lighting.packed_roughness, lighting.packed_metallic, nk, eye[k], lighting)
        np.testing.assert_allclose(got[k], want, rtol=1e-9, atol=1e-12)


def test_blender_default_light_on_a_facing_surface():
    # A surface facing the viewer under the Default light, Blender's 0.4
    # roughness: the key light (0.52 diffuse, wrap 0) gives 0.789 of it (the
    # reciprocal estimate of 1 is 0.934), plus a little of light 2.
    rgb = shade_solid(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), (1.0, 1.0, 1.0), default_lighting())
    assert rgb.shape == (3,) and np.all((0.3 < rgb) & (rgb < 0.7))
    flat_wrap = shade_solid(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), (1.0, 1.0, 1.0),
                            SolidLighting.from_blender(DEFAULT_LIGHTS, (0.0, 0.0, 0.0), False))
    assert flat_wrap[0] == pytest.approx(0.844415 * f32_rcp(1.0) * 0.521083
                                         + (0.212999 + 0.478261) * f32_rcp(1.478261 ** 2) * 0.038403, rel=1e-6)


def test_reciprocal_estimate_is_blenders_bit_trick():
    assert fast_reciprocal(np.array([1.0]))[0] == pytest.approx(0.93443364, abs=1e-8)
    x = np.linspace(1.0, 4.0, 50)
    assert np.all(np.abs(fast_reciprocal(x) * x - 1) < 0.13)


def test_unused_lights_give_nothing_and_bad_input_is_refused():
    lights = [(False, (0, 0, 1), (1, 1, 1), (1, 1, 1), 0.5)] * 4
    lit = SolidLighting.from_blender(lights, (0.1, 0.2, 0.3), False)
    np.testing.assert_allclose(shade_solid(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), (1, 1, 1), lit),
                               (0.1, 0.2, 0.3))
    with pytest.raises(SlimInputError, match="4 solid lights"):
        SolidLighting.from_blender(lights[:3], (0, 0, 0), True)
    with pytest.raises(SlimInputError, match="roughness"):
        default_lighting(roughness=1.5)
    with pytest.raises(SlimInputError, match="studio light"):
        RenderOptions(shading="solid")


def test_world_space_lighting_turns_with_the_view():
    # Identity view, no turn: a light along the studio light's y (up) shines from world +z.
    r = world_lighting_rotation(np.eye(3), 0.0)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    turned = world_lighting_rotation(np.eye(3), math.pi / 2) @ [1.0, 0.0, 0.0]
    np.testing.assert_allclose(turned, [0.0, -1.0, 0.0], atol=1e-15)
