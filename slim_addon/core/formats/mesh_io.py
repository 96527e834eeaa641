"""Write triangle meshes with vertex normals: binary PLY or OBJ, atomically.

    write_mesh(path, vertices, faces, normals=None)   format by extension

PLY: binary little-endian, float32 x y z nx ny nz per vertex and a uchar/int
vertex_indices list per face (what Blender, trimesh and MeshLab read).
OBJ: `v`, `vn` and `f a//a b//b c//c` lines with 9 significant digits.
The file is written to a temporary file in the same folder and renamed over
the target, so a failure never leaves a half-written mesh.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ..errors import SlimInputError
from .model_io import atomic_write_bytes

MESH_FORMATS = (".ply", ".obj")


def mesh_format(path) -> str:
    ext = Path(path).suffix.lower()
    if ext not in MESH_FORMATS:
        raise SlimInputError(f"{os.fspath(path)}: unsupported mesh extension {ext or '(none)'!r} "
                             f"(expected {' or '.join(MESH_FORMATS)})")
    return ext


def write_mesh(path, vertices, faces, normals=None, comment: str | None = None) -> None:
    fmt = mesh_format(path)
    v, f, n = _checked(vertices, faces, normals)
    data = _ply_bytes(v, f, n, comment) if fmt == ".ply" else _obj_bytes(v, f, n, comment)
    atomic_write_bytes(path, data)


def _checked(vertices, faces, normals):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SlimInputError(f"mesh vertices must be an (N, 3) array, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise SlimInputError("mesh vertices must be finite")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise SlimInputError(f"mesh faces must be an (F, 3) integer array, got shape {f.shape} of {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise SlimInputError(f"mesh faces index vertices outside 0..{len(v) - 1}")
    if len(v) >= 2 ** 31:
        raise SlimInputError("mesh has too many vertices for 32-bit face indices")
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape or not np.all(np.isfinite(n)):
            raise SlimInputError(f"mesh normals must be finite and of shape {v.shape}, got {n.shape}")
    return v, f.astype(np.int64), n


def _ply_bytes(v, f, n, comment) -> bytes:
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if n is not None else [])
    header = ["ply", "format binary_little_endian 1.0"]
    if comment:
        header.append("comment " + " ".join(str(comment).split()))
    header.append(f"element vertex {len(v)}")
    header += [f"property float {p}" for p in props]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    vert = np.concatenate([v, n], axis=1) if n is not None else v
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    return ("\n".join(header) + "\n").encode("ascii") + vert.astype("<f4").tobytes() + face.tobytes()


def _obj_bytes(v, f, n, comment) -> bytes:
    out = io.StringIO()
    if comment:
        out.write("# " + " ".join(str(comment).split()) + "\n")
    np.savetxt(out, v, fmt="v %.9g %.9g %.9g")
    if n is not None:
        np.savetxt(out, n, fmt="vn %.6f %.6f %.6f")
        np.savetxt(out, np.repeat(f + 1, 2, axis=1), fmt="f %d//%d %d//%d %d//%d")
    else:
        np.savetxt(out, f + 1, fmt="f %d %d %d")
    return out.getvalue().encode("ascii")
