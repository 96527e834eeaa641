"""Blender's Solid-mode Studio lighting (Workbench), for the "solid" shading.

The 3D view lights meshes in Solid shading with a studio light: four solid
lights (a direction towards the light in view space, a diffuse and a
specular colour, a "smooth" wrap), an ambient colour, and the material's
roughness and metallic. The preview lights the exact surface the same way,
so a SLIM object looks like the mesh beside it (and like its own render
mesh, which Blender draws under the preview). The model is Workbench's
`get_world_lighting` (workbench_world_light_lib.glsl, Blender 4.x), written
again here in float64 and ported line by line to gpu_shaders/slim_pass3_frag.glsl
(`shade_solid`). Two of Blender's approximations are kept on purpose,
because the point is to equal its pixels: the reciprocal of wrapped
lighting is its bit-trick estimate (`fast_reciprocal`, up to 12 % off), and
the roughness is remapped and stored in 8 bits as Blender packs it.

`SolidLighting.from_blender` is filled by the Blender layer from
`View3DShading.selected_studio_light` (blender/viewport_look.py); this
module never imports bpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SlimInputError

LIGHTS = 4  # Blender's studio lights have four solid lights
# Workbench: specular colour of a dielectric, the fresnel fall-off and the
# shininess range of its normalized Blinn lobe.
DIELECTRIC_SPECULAR = 0.05
FRESNEL_EXPONENT = -8.35
GLOSS_EXPONENT_SCALE, GLOSS_EXPONENT_BIAS = 10.0, 1.0
BLINN_NORMALIZATION = 0.125  # (shininess + 8) / 8, the lights' power already divided by pi
SPECULAR_ENERGY_WEIGHT = 0.33333  # the specular colour's mean, taken from the diffuse
# The bit pattern whose difference with a float's approximates 1 / x
# ([Drobot2014a], as Workbench uses it).
RECIPROCAL_MAGIC = 0x7EEF370B
# Material defaults Workbench gives colours without a material (Object,
# Single, or no material): roughness 0.4, not metallic.
DEFAULT_ROUGHNESS, DEFAULT_METALLIC = 0.4, 0.0
# Blender's "Default" studio light (its preferences' four solid lights, as
# bpy 5.0.1 and the 4.3 and 5.2 binaries report them): what "solid"
# shading uses away from Blender (the CLI's --shading solid, tests).
# (use, direction towards the light in camera space, diffuse, specular, smooth)
BLENDER_DEFAULT_LIGHTS = (
    (True, (-0.352546, 0.170931, -0.920051), (0.033103,) * 3, (0.266761,) * 3, 0.526620),
    (True, (-0.408163, 0.346939, 0.844415), (0.521083, 0.538226, 0.538226), (0.599030,) * 3, 0.0),
    (True, (0.521739, 0.826087, 0.212999), (0.038403, 0.034357, 0.049530), (0.106102, 0.125981, 0.158523), 0.478261),
    (True, (0.624519, -0.562067, -0.542269), (0.090838, 0.082080, 0.072255), (0.106535, 0.084771, 0.066080), 0.2),
)


@dataclass(frozen=True)
class SolidLighting:
    """One studio light and material, as Workbench shades with them."""

    directions: np.ndarray  # (4, 3) unit vectors towards the lights, camera space (x right, y up, z to the viewer)
    diffuse: np.ndarray  # (4, 3) linear RGB
    specular: np.ndarray  # (4, 3)
    smooth: np.ndarray  # (4,) wrap in [0, 1]
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))
    use_specular: bool = True
    roughness: float = DEFAULT_ROUGHNESS  # the material's, before Blender's remap
    metallic: float = DEFAULT_METALLIC

    def __post_init__(self) -> None:
        for name, shape in (("directions", (LIGHTS, 3)), ("diffuse", (LIGHTS, 3)), ("specular", (LIGHTS, 3)),
                            ("smooth", (LIGHTS,)), ("ambient", (3,))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise SlimInputError(f"solid lighting {name} must be finite with shape {shape}")
            object.__setattr__(self, name, value)
        for name in ("roughness", "metallic"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise SlimInputError(f"solid lighting {name} must lie in [0, 1], got {value}")
            object.__setattr__(self, name, value)

    def key(self) -> bytes:
        """Equal for equal lighting (frame caches compare it)."""
        arrays = (self.directions, self.diffuse, self.specular, self.smooth, self.ambient,
                  np.array([self.use_specular, self.roughness, self.metallic], dtype=np.float64))
        return b"".join(a.tobytes() for a in arrays)

    @property
    def packed_roughness(self) -> float:
        """Blender's remap to Disney roughness (sqrt), stored in 8 bits."""
        return _unit_byte(np.sqrt(self.roughness))

    @property
    def packed_metallic(self) -> float:
        return _unit_byte(self.metallic)

    @classmethod
    def from_blender(cls, lights, ambient, use_specular: bool, rotation=None, roughness: float = DEFAULT_ROUGHNESS,
                     metallic: float = DEFAULT_METALLIC) -> "SolidLighting":
        """From a studio light's solid lights [(use, direction, diffuse,
        specular, smooth)] (unused ones contribute nothing, as in Blender).
        `rotation` (3, 3): world-space lighting's rotation into camera
        space (None: the lights are in camera space already)."""
        rows = list(lights)[:LIGHTS]
        if len(rows) != LIGHTS:
            raise SlimInputError(f"a studio light has {LIGHTS} solid lights, got {len(rows)}")
        directions, diffuse, specular, smooth = [], [], [], []
        for use, direction, col, spec, wrap in rows:
            d = np.asarray(direction, dtype=np.float64)
            if rotation is not None:
                d = np.asarray(rotation, dtype=np.float64) @ d
            on = bool(use)
            directions.append(d if on else np.array([1.0, 0.0, 0.0]))
            diffuse.append(np.asarray(col, dtype=np.float64) if on else np.zeros(3))
            specular.append(np.asarray(spec, dtype=np.float64) if on else np.zeros(3))
            smooth.append(float(wrap) if on else 0.0)
        return cls(np.array(directions), np.array(diffuse), np.array(specular), np.array(smooth),
                   np.asarray(ambient, dtype=np.float64), bool(use_specular), float(roughness), float(metallic))


def _unit_byte(x) -> float:
    return float(np.clip(np.round(float(x) * 255.0), 0, 255) / 255.0)


def world_lighting_rotation(view_rotation: np.ndarray, rotate_z: float) -> np.ndarray:
    """World-space lighting: a studio light's directions (y up) turned by
    `rotate_z` about the world's z and into camera space by the view's
    rotation (3, 3), as Workbench's get_world_shading_rotation_matrix."""
    c, s = np.cos(-rotate_z), np.sin(-rotate_z)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    y_up_to_z_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return np.asarray(view_rotation, dtype=np.float64) @ rz @ y_up_to_z_up


def fast_reciprocal(x: np.ndarray) -> np.ndarray:
    """1 / x as Workbench estimates it: the float32 bit pattern subtracted
    from RECIPROCAL_MAGIC (positive x)."""
    bits = np.asarray(x, dtype=np.float32).view(np.int32)
    return (np.int32(RECIPROCAL_MAGIC) - bits).view(np.float32).astype(np.float64)


def wrapped_lighting(nl: np.ndarray, wrap: np.ndarray) -> np.ndarray:
    w1 = wrap + 1.0
    return np.clip((nl + wrap) * fast_reciprocal(w1 * w1), 0.0, 1.0)


def shade_solid(normals: np.ndarray, to_eye: np.ndarray, base_color, lighting: SolidLighting) -> np.ndarray:
    """Linear RGB (..., 3) for unit camera-space normals and unit vectors
    towards the eye (..., 3), two-sided (normals turned to the viewer);
    `base_color` one RGB or one per normal. Not clipped: Blender's view
    transform takes values above 1."""
    shape = np.shape(normals)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    eye = np.broadcast_to(np.asarray(to_eye, dtype=np.float64), shape).reshape(-1, 3)
    base = np.broadcast_to(np.asarray(base_color, dtype=np.float64), shape).reshape(-1, 3)
    n_dot_eye = np.sum(n * eye, axis=1, keepdims=True)
    n = np.where(n_dot_eye < 0, -n, n)
    n_dot_eye = np.abs(n_dot_eye)
    roughness, metallic = lighting.packed_roughness, lighting.packed_metallic
    wrap, lights = lighting.smooth, lighting.directions  # (4,), (4, 3)
    diff_nl = n @ lights.T  # (P, 4)
    diffuse_light = lighting.ambient + wrapped_lighting(diff_nl, wrap) @ lighting.diffuse
    if lighting.use_specular:
        diffuse_color = base * (1.0 - metallic)
        specular_color = DIELECTRIC_SPECULAR * (1.0 - metallic) + base * metallic
        reflected = 2.0 * n_dot_eye * n - eye  # -reflect(I, N)
        half = lights[None, :, :] + eye[:, None, :]
        half = half / np.linalg.norm(half, axis=-1, keepdims=True)
        spec_angle = np.clip(np.einsum("plk,pk->pl", half, n), 0.0, 1.0)
        spec_nl = np.clip(diff_nl, 0.0, 1.0)
        gloss = (1.0 - roughness) * (1.0 - wrap)
        shininess = np.exp2(GLOSS_EXPONENT_SCALE * gloss + GLOSS_EXPONENT_BIAS)
        blinn = spec_angle ** shininess * spec_nl * (shininess * BLINN_NORMALIZATION + 1.0)
        env = wrapped_lighting(reflected @ lights.T, wrap + (1.0 - wrap) * roughness)
        lobe = blinn + (env - blinn) * (wrap * wrap)
        specular_light = lighting.ambient + lobe @ lighting.specular
        fresnel = np.exp2(FRESNEL_EXPONENT * np.clip(n_dot_eye, 0.0, 1.0)) * (1.0 - roughness)
        specular_color = specular_color + (1.0 - specular_color) * fresnel
        specular_light = specular_light * specular_color
    else:
        diffuse_color, specular_color = base, np.zeros_like(base)
        specular_light = np.zeros_like(base)
    spec_energy = specular_color.sum(axis=1, keepdims=True) * SPECULAR_ENERGY_WEIGHT
    rgb = diffuse_light * diffuse_color * (1.0 - spec_energy) + specular_light
    return rgb.reshape(shape)


def default_lighting(use_specular: bool = True, **kw) -> SolidLighting:
    """Blender's Default studio light, no ambient (as Blender's)."""
    return SolidLighting.from_blender(BLENDER_DEFAULT_LIGHTS, (0.0, 0.0, 0.0), use_specular, **kw)
