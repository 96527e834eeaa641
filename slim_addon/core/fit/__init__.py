"""Fitting a SLIM surface to a scan, hierarchically and with the lowest
degree that meets the tolerance (fitter), with normal estimation (normals),
spatial indices (spatial) and scan-to-surface error measures (metrics)."""

from .fitter import FitOptions, fit_points, fit_scan, tolerance_for

__all__ = ["FitOptions", "fit_points", "fit_scan", "tolerance_for"]
