"""Level of detail: the hierarchy flattened to breadth-first arrays
(hierarchy) and the per-view cut with frustum culling (cut)."""

from .cut import LodCutter, LodSettings, ViewSpec, lod_cut
from .hierarchy import FlatHierarchy, flatten_hierarchy

__all__ = ["FlatHierarchy", "LodCutter", "LodSettings", "ViewSpec", "flatten_hierarchy", "lod_cut"]
