"""Meshes from the surface: the blended field at arbitrary points (field),
consistent node signs (orient) and the sparse polygonizer (polygonize)."""

from .field import SlimField
from .orient import orient_model
from .polygonize import PolygonMesh, polygonize

__all__ = ["PolygonMesh", "SlimField", "orient_model", "polygonize"]
