"""LAS / LAZ point clouds (airborne and mobile LiDAR) through laspy, with
lazrs as its LAZ backend: the CLI's optional extra (requirements-cluster.txt,
the project's [las] extra); the extension does not ship them.

    read_las(path) -> points (N, 3) float64
    read_las_colored(path) -> (points, linear RGB (N, 3) or None)

Points are read CHUNK_POINTS at a time and scaled to float64 (LAS stores
integers with a scale and an offset, often 1e5..1e7 units from the origin:
float64 keeps the millimetres).  LAS carries no normals: the fitter
estimates them.  Point formats with colour (2, 3, 5, 7, 8, 10) store 16-bit
RGB; many writers put 8-bit values there, so colours whose maximum is at
most 255 are read as 8-bit; all are sRGB-decoded (scan_io.ply_colors'
rule), and a file whose colours are all zero has none."""

from __future__ import annotations

import os

import numpy as np

from ..errors import SlimInputError

CHUNK_POINTS = 2_000_000  # points decoded at once: bounds laspy's record buffers


def read_las(path) -> np.ndarray:
    return read_las_colored(path)[0]


def read_las_colored(path) -> tuple[np.ndarray, np.ndarray | None]:
    name = os.fspath(path)
    try:
        import laspy
    except ImportError:
        raise SlimInputError(f"{name}: reading LAS / LAZ needs laspy and lazrs "
                             "(pip install -r requirements-cluster.txt)") from None
    try:
        with laspy.open(name) as reader:
            count = int(reader.header.point_count)
            has_rgb = {"red", "green", "blue"} <= set(reader.header.point_format.dimension_names)
            points = np.empty((count, 3))
            rgb = np.empty((count, 3), dtype=np.uint16) if has_rgb else None
            at = 0
            for chunk in reader.chunk_iterator(CHUNK_POINTS):
                n = len(chunk)
                points[at:at + n, 0] = chunk.x
                points[at:at + n, 1] = chunk.y
                points[at:at + n, 2] = chunk.z
                if rgb is not None:
                    rgb[at:at + n, 0], rgb[at:at + n, 1], rgb[at:at + n, 2] = chunk.red, chunk.green, chunk.blue
                at += n
    except (laspy.errors.LaspyException, OSError, ValueError, EOFError) as exc:
        raise SlimInputError(f"{name}: not a readable LAS / LAZ file: {str(exc)[:200]}") from None
    if at != count:
        raise SlimInputError(f"{name}: the header promises {count} points, the file holds {at}")
    return points, _linear_colors(rgb)


def _linear_colors(rgb: np.ndarray | None) -> np.ndarray | None:
    from ..model.colours import srgb_to_linear

    if rgb is None or not rgb.size or not rgb.any():
        return None
    scale = 255.0 if rgb.max() <= 255 else 65535.0
    return srgb_to_linear(rgb.astype(np.float64) / scale)
