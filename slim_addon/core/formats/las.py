"""LAS / LAZ point clouds (airborne and mobile LiDAR) through laspy, with
lazrs as its LAZ backend: the CLI's optional extra (requirements-cluster.txt,
the project's [las] extra); the extension does not ship them.

    read_las(path) -> points (N, 3) float64

Points are read CHUNK_POINTS at a time and scaled to float64 (LAS stores
integers with a scale and an offset, often 1e5..1e7 units from the origin:
float64 keeps the millimetres).  LAS carries no normals: the fitter
estimates them."""

from __future__ import annotations

import os

import numpy as np

from ..errors import SlimInputError

CHUNK_POINTS = 2_000_000  # points decoded at once: bounds laspy's record buffers


def read_las(path) -> np.ndarray:
    name = os.fspath(path)
    try:
        import laspy
    except ImportError:
        raise SlimInputError(f"{name}: reading LAS / LAZ needs laspy and lazrs "
                             "(pip install -r requirements-cluster.txt)") from None
    try:
        with laspy.open(name) as reader:
            count = int(reader.header.point_count)
            points = np.empty((count, 3))
            at = 0
            for chunk in reader.chunk_iterator(CHUNK_POINTS):
                n = len(chunk)
                points[at:at + n, 0] = chunk.x
                points[at:at + n, 1] = chunk.y
                points[at:at + n, 2] = chunk.z
                at += n
    except (laspy.errors.LaspyException, OSError, ValueError, EOFError) as exc:
        raise SlimInputError(f"{name}: not a readable LAS / LAZ file: {str(exc)[:200]}") from None
    if at != count:
        raise SlimInputError(f"{name}: the header promises {count} points, the file holds {at}")
    return points
