"""Big point-cloud files read in chunks, without trimesh or one string of
the whole file (scan_io.load_scan uses these above STREAM_BYTES).

    binary_ply_layout(path) -> PlyLayout | None   a binary PLY point cloud?
    read_binary_ply(path, layout) -> points, normals
    read_binary_ply_colored(path, layout) -> points, normals, colours
    read_text_chunked(path) -> points, normals, colours    XYZ / PTS / TXT
    split_text_columns(values) -> points, normals, colours  (both text readers)

Binary PLY: the vertex element is mapped (numpy memmap) and converted to
float64 CHUNK_POINTS rows at a time, so the only full-size arrays are the
float64 results.  Files with faces go to trimesh (meshes are not this big).
Text: blocks of TEXT_BLOCK_BYTES cut at line ends, each parsed by numpy in
one call when it has no comment; the rules are scan_io's (a PTS count line,
'#' and '//' comments, the columns after x y z as split_text_columns says).
Coordinates stay float64 however far from the origin (georeferenced scans)."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SlimInputError

STREAM_BYTES = 64 << 20  # files above this are streamed: trimesh and one-string parsing peak at ~10x the file
CHUNK_POINTS = 2_000_000  # rows converted at once: bounds the temporaries to ~100 MB
TEXT_BLOCK_BYTES = 32 << 20  # text read this much at a time

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


@dataclass
class PlyLayout:
    offset: int  # bytes before the vertex data
    count: int
    dtype: np.dtype  # one vertex record
    normals: bool
    colors: tuple | None = None  # the vertex colour property names (r, g, b), or None


def binary_ply_layout(path) -> PlyLayout | None:
    """The vertex records of a binary PLY point cloud (no faces, vertex the
    first element, scalar properties); None for anything else."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    stop = head.find(b"\n", end) + 1
    header = head[:end].decode("ascii", "replace")
    fmt = re.search(r"^format\s+(\S+)", header, re.M)
    if not fmt or fmt.group(1) not in ("binary_little_endian", "binary_big_endian"):
        return None
    order = "<" if fmt.group(1) == "binary_little_endian" else ">"
    elements: list[list] = []
    for line in header.splitlines():
        parts = line.split()
        if parts[:1] == ["element"] and len(parts) == 3:
            elements.append([parts[1], int(parts[2]), []])
        elif parts[:1] == ["property"] and elements:
            if parts[1] == "list" or parts[1] not in _PLY_TYPES or len(parts) != 3:
                elements[-1][2].append(None)
            else:
                elements[-1][2].append((parts[2], order + _PLY_TYPES[parts[1]]))
    if not elements or elements[0][0] != "vertex" or None in elements[0][2]:
        return None
    if any(count > 0 for name, count, _ in elements[1:] if name == "face"):
        return None
    names = [n for n, _ in elements[0][2]]
    if not {"x", "y", "z"} <= set(names) or len(set(names)) != len(names):
        return None
    dtype = np.dtype(elements[0][2])
    from .scan_io import _PLY_COLOR_NAMES

    colors = next((c for c in _PLY_COLOR_NAMES if set(c) <= set(names)), None)
    return PlyLayout(stop, elements[0][1], dtype, {"nx", "ny", "nz"} <= set(names), colors)


def read_binary_ply(path, layout: PlyLayout) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and normals (None without nx ny nz) of a binary PLY point cloud."""
    from dataclasses import replace

    return read_binary_ply_colored(path, replace(layout, colors=None))[:2]


def read_binary_ply_colored(path, layout: PlyLayout):
    """read_binary_ply plus the linear colours (None without colour properties)."""
    name = os.fspath(path)
    size = Path(path).stat().st_size
    if layout.offset + layout.count * layout.dtype.itemsize > size:
        raise SlimInputError(f"{name}: PLY header promises {layout.count} vertices, more than the file holds")
    rec = np.memmap(path, dtype=layout.dtype, mode="r", offset=layout.offset, shape=(layout.count,))
    points = np.empty((layout.count, 3))
    normals = np.empty((layout.count, 3)) if layout.normals else None
    colors = np.empty((layout.count, 3)) if layout.colors else None
    for s in range(0, layout.count, CHUNK_POINTS):
        part = rec[s:s + CHUNK_POINTS]
        for k, axis in enumerate("xyz"):
            points[s:s + len(part), k] = part[axis]
            if normals is not None:
                normals[s:s + len(part), k] = part["n" + axis]
        if colors is not None:
            from .scan_io import ply_colors

            colors[s:s + len(part)] = ply_colors({k: part[k] for k in layout.colors})
    del rec
    return points, normals, colors


def _blocks(path):
    """The file in byte blocks cut after a line end."""
    with open(path, "rb") as fh:
        rest = b""
        while True:
            data = fh.read(TEXT_BLOCK_BYTES)
            if not data:
                if rest.strip():
                    yield rest
                return
            data = rest + data
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                rest = data
                continue
            yield data[:cut]
            rest = data[cut:]


def _line_widths(text: bytes) -> np.ndarray:
    """Whitespace-separated fields on each non-blank line of a block."""
    b = np.frombuffer(text, dtype=np.uint8)
    space = (b == 32) | (b == 9) | (b == 10) | (b == 13)
    start = ~space & np.r_[True, space[:-1]]
    line = np.cumsum(b == 10) - (b == 10)  # a line's newline belongs to it
    counts = np.bincount(line[start], minlength=int(line[-1]) + 1 if len(line) else 0)
    return counts[counts > 0]


def read_text_chunked(path):
    name = os.fspath(path)
    parts, ncol, line_no, first = [], None, 0, True
    for block in _blocks(path):
        if first and b"\x00" in block[:4096]:
            raise SlimInputError(f"{name}: not a text point file (binary bytes)")
        text = block.replace(b",", b" ").replace(b";", b" ")
        if b"#" in text or b"//" in text or first:
            lines = [ln for ln in text.split(b"\n") if ln.strip() and not ln.lstrip().startswith((b"#", b"//"))]
            if first and lines and len(lines[0].split()) == 1 and len(lines) > 1:
                lines = lines[1:]  # a PTS count line
            first = False
            if not lines:
                continue
            text = b"\n".join(lines) + b"\n"
        widths = _line_widths(text)
        if widths.size == 0:
            continue
        if ncol is None:
            ncol = int(widths[0])
            if ncol < 3:
                raise SlimInputError(f"{name}: line 1 has {ncol} column(s); a point needs x y z")
        bad = np.flatnonzero(widths != ncol)
        if bad.size:
            raise SlimInputError(f"{name}: point line {line_no + bad[0] + 1} has {widths[bad[0]]} columns, "
                                 f"expected {ncol}")
        rows = len(widths)
        try:
            values = np.array(text.split(), dtype=np.float64)
        except ValueError:
            raise SlimInputError(f"{name}: a point line near line {line_no + 1} holds something that is not "
                                 "a number") from None
        parts.append(values.reshape(rows, ncol)[:, :9])
        line_no += rows
    if not parts:
        raise SlimInputError(f"{name}: the file holds no points")
    values = np.concatenate(parts)
    del parts
    return split_text_columns(values, ncol)


def split_text_columns(values: np.ndarray, ncol: int | None = None):
    """(points, normals or None, linear colours or None) of a text scan's
    (rows, columns) values; `ncol` the file's column count when `values`
    keeps only its first nine.  Columns 4-6 are normals when they are unit
    length; the colour columns are then 7-9, else 4-6 (x y z r g b), or 5-7
    in a 7-column file (PTS: x y z intensity r g b).  They are colours when
    every value is in [0, 255] and either all are integers (0-255) or none
    exceeds 1 (0-1); both are sRGB-decoded.  Anything else (intensities,
    labels) is ignored."""
    from ..model.colours import srgb_to_linear

    ncol = values.shape[1] if ncol is None else ncol
    points = np.ascontiguousarray(values[:, :3])
    normals = None
    if ncol >= 6:
        length = np.linalg.norm(values[:, 3:6], axis=1)
        if np.mean(np.abs(length - 1.0) < 1e-2) > 0.95:
            normals = np.ascontiguousarray(values[:, 3:6])
    if normals is not None:
        first = 6 if ncol >= 9 else None
    else:
        first = 4 if ncol == 7 else 3 if ncol == 6 else None
    colors = None
    if first is not None and len(values):
        cand = values[:, first:first + 3]
        top = float(cand.max()) if np.all(np.isfinite(cand)) else np.inf
        if float(cand.min()) >= 0 and top <= 255:
            if np.all(cand == np.round(cand)) and top > 1:
                colors = srgb_to_linear(cand / 255.0)
            elif top <= 1:
                colors = srgb_to_linear(cand)
    return points, normals, colors