"""Options shared by the CPU reference renderer and the GPU passes."""

from __future__ import annotations

from dataclasses import dataclass

SHADING_MODES = ("studio", "normal")

# Pass 2 neighbourhood: a node contributes when its hit lies within
# KAPPA * r of p-hat along the ray (docs/RENDERING.md).
KAPPA = 0.5


@dataclass
class RenderOptions:
    shading: str = "studio"  # "studio" | "normal"
    base_color: tuple[float, float, float] = (0.80, 0.80, 0.82)
    # None: on for oriented models, off otherwise (never on for unoriented ones).
    backface_culling: bool | None = None

    def __post_init__(self) -> None:
        if self.shading not in SHADING_MODES:
            from ..errors import SlimInputError

            raise SlimInputError(f"shading must be one of {SHADING_MODES}, got {self.shading!r}")

    def culling_for(self, oriented: bool) -> bool:
        if not oriented:
            return False
        return True if self.backface_culling is None else bool(self.backface_culling)
