"""Options shared by the CPU reference renderer and the GPU passes."""

from __future__ import annotations

from dataclasses import dataclass

from .. import defaults
from .solid_light import SolidLighting

# studio: the add-on's key and fill light; normal: normals as colours; flat:
# the base colour unlit (Blender's Flat lighting); solid: Blender's Studio
# lighting with a given studio light (solid_light.py, RenderOptions.solid).
SHADING_MODES = ("studio", "normal", "flat", "solid")

# Pass 2 neighbourhood: a node contributes when its hit lies within
# KAPPA * r of p-hat along the ray (docs/RENDERING.md).
KAPPA = 0.5

# Safeguarded Newton/bisection steps per monotone piece of a cubic, on the
# CPU (core/render/intersect.py) and on the GPU (SLIM_CUBIC_ITERATIONS).
# Both loops stop once no root moves: Newton converges in < 10 steps, and
# the budget only bounds the bisection tail (~60 halvings of [-1, 1] reach
# float64 resolution; float32 stops sooner, except towards 0 through its
# subnormals).
CUBIC_ITERATIONS = 64


@dataclass
class RenderOptions:
    shading: str = defaults.SHADING  # one of SHADING_MODES
    base_color: tuple[float, float, float] = defaults.BASE_COLOR
    # None: on for oriented models unless a clipping region cuts them open
    # (clip_region.py: the inside then shows), off otherwise; never on for
    # unoriented ones.
    backface_culling: bool | None = None
    solid: SolidLighting | None = None  # the studio light of "solid" shading

    def __post_init__(self) -> None:
        from ..errors import SlimInputError

        if self.shading not in SHADING_MODES:
            raise SlimInputError(f"shading must be one of {SHADING_MODES}, got {self.shading!r}")
        if self.shading == "solid" and self.solid is None:
            raise SlimInputError("solid shading needs a studio light (RenderOptions.solid)")

    def culling_for(self, oriented: bool, clipped: bool = False) -> bool:
        if not oriented:
            return False
        return not clipped if self.backface_culling is None else bool(self.backface_culling)
