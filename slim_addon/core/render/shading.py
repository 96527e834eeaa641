"""Pixel shading of docs/RENDERING.md ("studio", "normal" and "flat" modes;
"solid" is Blender's Studio lighting, solid_light.py).

gpu_shaders/slim_pass3_frag.glsl ports this formula; its constants reach
the shader from here as #defines (slim_addon/gpu/contract.py).
"""

from __future__ import annotations

import numpy as np

from ..defaults import BASE_COLOR, SHADING
from ..errors import SlimInputError
from .options import SHADING_MODES
from .solid_light import SolidLighting, shade_solid

# Directions towards the lights in camera space (x right, y up, z towards
# the viewer): a key light above left, a dim fill from the right.
KEY_LIGHT_TOWARDS = (-0.4, 0.6, 1.0)
FILL_LIGHT_TOWARDS = (0.7, 0.1, 0.5)
KEY_LIGHT = np.array(KEY_LIGHT_TOWARDS) / np.linalg.norm(KEY_LIGHT_TOWARDS)
FILL_LIGHT = np.array(FILL_LIGHT_TOWARDS) / np.linalg.norm(FILL_LIGHT_TOWARDS)
KEY_STRENGTH, FILL_STRENGTH, AMBIENT = 0.75, 0.30, 0.15
SPECULAR_STRENGTH, SHININESS = 0.25, 40.0


def to_camera_space(vectors: np.ndarray, basis: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Model-space directions (..., 3) in camera space (x right, y up, z
    towards the viewer); basis = Camera.basis() = (right, up, forward)."""
    right, up, fwd = basis
    return np.stack([dot3(vectors, right), dot3(vectors, up), -dot3(vectors, fwd)], axis=-1)


def dot3(a: np.ndarray, v) -> np.ndarray:
    """a (..., 3) . v (3,), written out: unlike matmul (BLAS), every row
    rounds the same way whatever the array's length or alignment, so a pixel
    gets the same value however the image is tiled."""
    return a[..., 0] * v[0] + a[..., 1] * v[1] + a[..., 2] * v[2]


def shade(normals: np.ndarray, view_dirs: np.ndarray, basis, mode: str = SHADING,
          base_color=BASE_COLOR, solid: SolidLighting | None = None) -> np.ndarray:
    """RGB (..., 3) in [0, 1] for unit model-space normals and the unit ray
    directions d (..., 3) that saw them.  base_color: one RGB, or one per
    normal (..., 3) (a model's blended node colours). `solid`: the studio
    light of mode "solid" (solid_light.py; not clipped above 1)."""
    if mode not in SHADING_MODES:
        raise SlimInputError(f"shading must be one of {SHADING_MODES}, got {mode!r}")
    normals = np.asarray(normals, dtype=np.float64)
    if mode == "normal":
        return np.clip(0.5 + 0.5 * normals, 0.0, 1.0)
    base = np.asarray(base_color, dtype=np.float64)
    if mode == "flat":
        return np.clip(np.broadcast_to(base, normals.shape), 0.0, 1.0).copy()
    if mode == "solid":
        if solid is None:
            raise SlimInputError("solid shading needs a studio light")
        to_eye = -to_camera_space(np.asarray(view_dirs, dtype=np.float64), basis)
        return shade_solid(to_camera_space(normals, basis), to_eye, base, solid)

    n = to_camera_space(normals, basis)
    v = -to_camera_space(np.asarray(view_dirs, dtype=np.float64), basis)
    # Two-sided lighting: the normal turned to face the viewer.
    n = np.where((np.sum(n * v, axis=-1) < 0)[..., None], -n, n)
    diffuse = (KEY_STRENGTH * np.maximum(dot3(n, KEY_LIGHT), 0.0)
               + FILL_STRENGTH * np.maximum(dot3(n, FILL_LIGHT), 0.0))
    half = KEY_LIGHT + v
    half_len = np.linalg.norm(half, axis=-1, keepdims=True)
    half = half / np.where(half_len > 0, half_len, 1.0)
    specular = SPECULAR_STRENGTH * np.maximum(np.sum(n * half, axis=-1), 0.0) ** SHININESS
    rgb = base * (AMBIENT + diffuse)[..., None] + specular[..., None]
    return np.clip(rgb, 0.0, 1.0)
