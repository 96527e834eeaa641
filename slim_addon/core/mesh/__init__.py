"""Meshes from the surface: the blended field at arbitrary points (field),
consistent node signs (orient), the sparse polygonizer (polygonize, on the
hashed lattice of lattice) and the measures of its meshes (measure)."""

from .field import SlimField
from .measure import mesh_topology, zero_set_distance
from .orient import orient_model
from .polygonize import PolygonMesh, polygonize

__all__ = ["PolygonMesh", "SlimField", "mesh_topology", "orient_model", "polygonize", "zero_set_distance"]
