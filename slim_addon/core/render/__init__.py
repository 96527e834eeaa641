"""The float64 reference ray caster (raycast), the exact definition the GPU
passes are measured against: cameras (camera), per-node ray roots
(intersect), screen rectangles of supports (screen_bounds), shading
(shading) and the options both renderers share (options)."""

from .camera import Camera
from .options import RenderOptions
from .raycast import RayHits, render, render_with_stats

__all__ = ["Camera", "RayHits", "RenderOptions", "render", "render_with_stats"]
