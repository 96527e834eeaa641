"""What the caller asks of a fit (FitOptions, tolerance_for) and how it hears
back (progress reports, cancellation)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from ..defaults import FIT_MAX_DEGREE, FIT_TOLERANCE
from ..errors import SlimCancelled, SlimInputError
from .constants import CURVATURE_WEIGHT, MORTON_DEPTH, NORMAL_WEIGHT, SPHERE_MIN_POINTS

ProgressFn = Callable[[float, str], object]


@dataclass
class FitOptions:
    tolerance: float = FIT_TOLERANCE
    relative: bool = True  # tolerance as a fraction of the bounding-box diagonal
    max_degree: int = FIT_MAX_DEGREE
    max_level: int | None = None  # None: deep enough for the tolerance
    min_points: int = SPHERE_MIN_POINTS
    normal_weight: float = NORMAL_WEIGHT
    curvature_weight: float = CURVATURE_WEIGHT
    coverage: bool = True  # keep surface near the data (subdivide / shrink otherwise)
    remove_outliers: bool = True
    # Mesh scans: give the faces between supports leaves of their own
    # (closure.py), which closes most pinholes of closed meshes (issue 19).
    # None (the default): on for closed meshes (no hole or border), where a
    # gap between supports is a hole a ray sees through; off for open
    # meshes, where it cost 7.7 of 18.2 CPU s and 1,003 extra leaves on the
    # bunny (docs/FITTING.md, step 6).  True / False: on / off for any mesh.
    close_mesh_gaps: bool | None = None

    def check(self) -> "FitOptions":
        if not (isinstance(self.tolerance, (int, float)) and math.isfinite(self.tolerance) and self.tolerance > 0):
            raise SlimInputError(f"tolerance must be a finite number > 0, got {self.tolerance!r}")
        if self.relative and self.tolerance >= 0.5:
            raise SlimInputError(f"a relative tolerance must be < 0.5 of the diagonal, got {self.tolerance}")
        if self.max_degree not in (1, 2, 3):
            raise SlimInputError(f"max degree must be 1, 2 or 3, got {self.max_degree!r}")
        if self.max_level is not None and not (0 <= int(self.max_level) <= MORTON_DEPTH):
            raise SlimInputError(f"max level must be 0..{MORTON_DEPTH}, got {self.max_level!r}")
        if self.close_mesh_gaps not in (None, True, False):
            raise SlimInputError("close mesh gaps must be None (closed meshes only), True or False, "
                                 f"got {self.close_mesh_gaps!r}")
        if int(self.min_points) < 3:
            raise SlimInputError(f"min points must be >= 3, got {self.min_points!r}")
        return self


def tolerance_for(options: FitOptions, diagonal: float) -> float:
    """The absolute tolerance (model units) the options ask for."""
    return options.tolerance * diagonal if options.relative else float(options.tolerance)


class Progress:
    """Calls the caller's progress function with a clamped fraction; a
    callback returning False cancels the fit (SlimCancelled)."""

    def __init__(self, callback: ProgressFn | None):
        self.callback = callback

    def __call__(self, fraction: float, message: str) -> None:
        if self.callback is None:
            return
        if self.callback(float(min(max(fraction, 0.0), 1.0)), message) is False:
            raise SlimCancelled("fit cancelled")
