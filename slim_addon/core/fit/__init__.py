"""Fitting a SLIM surface to a scan, hierarchically and with the lowest
degree that meets the tolerance.

The face: FitOptions, fit_points, fit_scan, tolerance_for.  Inside, one
module per stage of the pipeline (pipeline.py says how they chain):
options, constants (every tuning constant), preparation, octree, local_fit,
selection, coverage, scan_distance, repair, assembly; and the tools they
share: normals (estimation and orientation), spatial (neighbour search),
geometry (closest-point distances), metrics (scan-to-surface errors)."""

from .options import FitOptions, tolerance_for
from .pipeline import fit_points, fit_scan

__all__ = ["FitOptions", "fit_points", "fit_scan", "tolerance_for"]
