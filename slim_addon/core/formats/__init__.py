"""Files in and out: `.slim` (slim) and `.slim2t` (slim2t) models chosen by
extension (model_io, which also writes every file atomically), scans
(scan_io), triangle meshes (mesh_io) and PNG images (image)."""

from .image import read_png, write_png
from .mesh_io import write_mesh
from .model_io import atomic_write_bytes, format_of, load_model, save_model
from .scan_io import Scan, load_scan, scan_from_arrays

__all__ = ["Scan", "atomic_write_bytes", "format_of", "load_model", "load_scan", "read_png",
           "save_model", "scan_from_arrays", "write_mesh", "write_png"]
