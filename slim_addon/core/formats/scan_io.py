"""Read scans: meshes (PLY, OBJ, STL, OFF, GLB/GLTF via trimesh) and point
clouds (PLY, XYZ/PTS/TXT text, LAS/LAZ through laspy), with or without
normals.  Point clouds bigger than scan_stream.STREAM_BYTES are read in
chunks (binary PLY mapped, text in blocks) instead of through trimesh.

    load_scan(path) -> Scan          clean points (+ normals, + faces, + colours)
    scan_from_arrays(points, normals=None, faces=None, colors=None) -> Scan

Vertex colours (PLY red/green/blue[/alpha], also r/g/b and diffuse_*, as
uchar, ushort or float; XYZ/PTS colour columns, see scan_stream.split_text_columns)
are display (sRGB-encoded) values: they are decoded to linear RGB in [0, 1]
at read (core/model/colours.py), alpha dropped.  A scan without them has
`colors` None.

Cleaning: rows with a non-finite coordinate are dropped, exact duplicate
positions are merged (faces remapped, degenerate faces dropped), mesh
vertices no face uses are dropped, normals that are not finite or zero are
forgotten (the fitter estimates them).  Mesh normals are the area-weighted
face normals, flipped when a closed mesh's volume comes out negative.
Anything unreadable becomes a SlimInputError naming the file and the problem.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SlimInputError
from ..model.colours import first_bad_color, srgb_to_linear

MESH_EXTENSIONS = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")
TEXT_EXTENSIONS = (".xyz", ".pts", ".txt", ".xyzn", ".pwn")
LAS_EXTENSIONS = (".las", ".laz")  # through laspy + lazrs, the CLI's optional extra (formats/las.py)
SCAN_EXTENSIONS = MESH_EXTENSIONS + TEXT_EXTENSIONS + LAS_EXTENSIONS
MAX_TEXT_BYTES = 2_000_000_000


@dataclass
class Scan:
    points: np.ndarray  # (N, 3) float64, finite, no exact duplicates
    normals: np.ndarray | None = None  # (N, 3) unit, or None
    faces: np.ndarray | None = None  # (F, 3) int64 into points, or None
    source: str = ""
    dropped: dict = field(default_factory=dict)  # what cleaning removed, by reason
    colors: np.ndarray | None = None  # (N, 3) float64 linear RGB in [0, 1], or None

    @property
    def is_mesh(self) -> bool:
        return self.faces is not None and len(self.faces) > 0

    def __len__(self) -> int:
        return len(self.points)


def load_scan(path: str | os.PathLike) -> Scan:
    name = os.fspath(path)
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in SCAN_EXTENSIONS:
        raise SlimInputError(f"{name}: unsupported scan extension {ext or '(none)'!r} "
                             f"(expected one of {', '.join(SCAN_EXTENSIONS)})")
    if p.is_dir():
        raise SlimInputError(f"{name}: is a directory, not a scan file")
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise SlimInputError(f"{name}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise SlimInputError(f"{name}: the file is empty")
    from . import scan_stream

    if ext in LAS_EXTENSIONS:
        from .las import read_las_colored

        points, colors = read_las_colored(p)
        scan = scan_from_arrays(points, None, None, colors, source=name)
    elif ext in TEXT_EXTENSIONS:
        if size > scan_stream.STREAM_BYTES:
            points, normals, colors = scan_stream.read_text_chunked(p)
        else:
            points, normals, colors = _read_text_points(p, size)
        scan = scan_from_arrays(points, normals, None, colors, source=name)
    else:
        layout = None
        if ext == ".ply":
            _check_ply_header(p, size)
            layout = scan_stream.binary_ply_layout(p) if size > scan_stream.STREAM_BYTES else None
        if layout is not None:
            points, normals, colors = scan_stream.read_binary_ply_colored(p, layout)
            return scan_from_arrays(points, normals, None, colors, source=name)
        points, normals, faces, colors = _read_with_trimesh(p, ext)
        scan = scan_from_arrays(points, normals, faces, colors, source=name)
    return scan


def scan_from_arrays(points, normals=None, faces=None, colors=None, source: str = "<arrays>") -> Scan:
    """Clean arrays into a Scan (see the module docstring).  `colors`:
    (N, 3) or (N, 4) linear RGB[A] in [0, 1] (alpha dropped), or None."""
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SlimInputError(f"{source}: points are not numbers: {exc}") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        if pts.size == 0:
            raise SlimInputError(f"{source}: the scan has no points")
        raise SlimInputError(f"{source}: points must be an (N, 3) array, got shape {pts.shape}")
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != pts.shape:
            raise SlimInputError(f"{source}: normals have shape {nrm.shape}, points {pts.shape}")
    col = _checked_colors(colors, pts, source)
    fcs = None
    if faces is not None and len(faces):
        fcs = np.asarray(faces)
        if fcs.ndim != 2 or fcs.shape[1] != 3 or not np.issubdtype(fcs.dtype, np.integer):
            raise SlimInputError(f"{source}: faces must be an (F, 3) integer array, got {fcs.shape} {fcs.dtype}")
        fcs = fcs.astype(np.int64)
        if fcs.min() < 0 or fcs.max() >= len(pts):
            raise SlimInputError(f"{source}: a face names a vertex outside 0..{len(pts) - 1}")
    dropped = {}

    finite = np.all(np.isfinite(pts), axis=1)
    if not finite.all():
        dropped["non_finite"] = int((~finite).sum())
    if fcs is not None:
        # Faces touching a dropped vertex go too.
        fcs = fcs[np.all(finite[fcs], axis=1)]
        used = np.zeros(len(pts), dtype=bool)
        used[fcs.ravel()] = True
        unref = finite & ~used
        if unref.any():
            dropped["unreferenced_vertices"] = int(unref.sum())
        keep = finite & used
    else:
        keep = finite
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    pts = pts[keep]
    if nrm is not None:
        nrm = nrm[keep]
    if col is not None:
        col = col[keep]
    if fcs is not None:
        fcs = remap[fcs]

    # Exact duplicates: keep the first occurrence.
    if len(pts):
        uniq, first, inverse = np.unique(pts, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        if len(uniq) < len(pts):
            dropped["duplicates"] = int(len(pts) - len(uniq))
            order = np.argsort(first)  # keep input order of first occurrences
            rank = np.empty_like(order)
            rank[order] = np.arange(len(order))
            pts = pts[first[order]]
            if nrm is not None:
                nrm = nrm[first[order]]
            if col is not None:
                col = col[first[order]]
            if fcs is not None:
                fcs = rank[inverse[fcs]]
    if fcs is not None:
        degenerate = (fcs[:, 0] == fcs[:, 1]) | (fcs[:, 1] == fcs[:, 2]) | (fcs[:, 2] == fcs[:, 0])
        if degenerate.any():
            dropped["degenerate_faces"] = int(degenerate.sum())
            fcs = fcs[~degenerate]
        if len(fcs) == 0:
            fcs = None
    if len(pts) == 0:
        raise SlimInputError(f"{source}: the scan has no usable points"
                             + (f" (dropped: {dropped})" if dropped else ""))

    if fcs is not None:
        nrm = _mesh_normals(pts, fcs)
    elif nrm is not None:
        length = np.linalg.norm(nrm, axis=1)
        good = np.isfinite(length) & (length > 1e-12)
        if not good.all():
            dropped["bad_normals"] = int((~good).sum())
            nrm = None  # partial normals: estimate them all, consistently
        else:
            nrm = nrm / length[:, None]
    return Scan(np.ascontiguousarray(pts), None if nrm is None else np.ascontiguousarray(nrm),
                fcs, source, dropped, None if col is None else np.ascontiguousarray(col))


def _checked_colors(colors, pts: np.ndarray, source: str) -> np.ndarray | None:
    if colors is None:
        return None
    try:
        col = np.asarray(colors, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SlimInputError(f"{source}: colours are not numbers: {exc}") from None
    if col.ndim != 2 or col.shape[0] != len(pts) or col.shape[1] not in (3, 4):
        raise SlimInputError(f"{source}: colours must be an (N, 3) or (N, 4) array for {len(pts)} points, "
                             f"got shape {col.shape}")
    col = col[:, :3]
    bad = first_bad_color(col)
    if bad is not None:
        row, finite = bad
        raise SlimInputError(f"{source}: point colours must be linear RGB in [0, 1]; point {row} has "
                             f"{col[row].tolist()}" if finite else
                             f"{source}: {int(np.count_nonzero(~np.isfinite(col).all(axis=1)))} point colour(s) "
                             f"are not finite (first: point {row})")
    return col


# PLY colour properties, in the order they are looked for.
_PLY_COLOR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


def ply_colors(fields: dict) -> np.ndarray | None:
    """Linear RGB (N, 3) from a PLY vertex element's columns (name -> 1D
    array), or None when it has no colour.  Integer types are scaled by
    their maximum (uchar 255, ushort 65535); floats are taken as 0-1 (0-255
    when some value exceeds 1); all are sRGB-decoded."""
    for names in _PLY_COLOR_NAMES:
        if all(k in fields for k in names):
            cols = [np.asarray(fields[k]).reshape(-1) for k in names]
            kind = cols[0].dtype
            raw = np.stack([c.astype(np.float64) for c in cols], axis=1)
            if np.issubdtype(kind, np.integer):
                raw = raw / float(np.iinfo(kind).max)
            elif raw.size and np.nanmax(raw) > 1.0:
                raw = raw / 255.0
            if not np.all(np.isfinite(raw)):
                return raw  # scan_from_arrays names the bad rows
            return srgb_to_linear(raw)
    return None


def _mesh_normals(pts: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    nrm = normals_from_mesh(pts, faces)
    if not np.all(np.linalg.norm(nrm, axis=1) > 0):
        return None  # zero-area fans: let the fitter estimate
    if _is_closed(faces):
        v = pts[faces]
        volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0
        if volume < 0:
            nrm = -nrm
    return nrm


def _is_closed(faces: np.ndarray) -> bool:
    """Every undirected edge used by exactly two faces."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0] * (int(faces.max()) + 1) + e[:, 1], return_counts=True)
    return bool(np.all(counts == 2))


# ------------------------------------------------------------------ trimesh
def _read_with_trimesh(p: Path, ext: str):
    import trimesh

    name = os.fspath(p)
    try:
        loaded = trimesh.load(name, file_type=ext[1:], process=False)
    except Exception as exc:  # trimesh raises many types on bad bytes
        raise SlimInputError(f"{name}: cannot parse as {ext[1:].upper()}: {_short(exc)}") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = list(loaded.geometry.values())
        if not geoms:
            raise SlimInputError(f"{name}: the file holds no geometry")
        try:
            loaded = loaded.dump(concatenate=True) if len(geoms) > 1 else _scene_geometry(loaded)
        except Exception as exc:
            raise SlimInputError(f"{name}: cannot combine the scene's geometry: {_short(exc)}") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = getattr(loaded, "faces", None)
    faces = np.asarray(faces) if faces is not None and len(faces) else None
    normals = None
    fields = _ply_vertex_fields(loaded, name) if ext == ".ply" else {}
    if faces is None and all(k in fields for k in ("nx", "ny", "nz")):
        normals = np.stack([fields[k].astype(np.float64) for k in ("nx", "ny", "nz")], axis=1)
    colors = ply_colors(fields) if fields else None
    if colors is not None and len(colors) != len(vertices):
        colors = None  # trimesh merged or split vertices: the columns no longer line up
    if len(vertices) == 0:
        raise SlimInputError(f"{name}: the scan has no points")
    return vertices, normals, faces, colors


def _scene_geometry(scene):
    """The single geometry of a scene with its node transform applied."""
    import trimesh

    dumped = scene.dump(concatenate=False)
    geom = dumped[0] if isinstance(dumped, list) else dumped
    if isinstance(geom, trimesh.Trimesh) or hasattr(geom, "vertices"):
        return geom
    raise SlimInputError("the scene's geometry is neither a mesh nor a point cloud")


def _ply_vertex_fields(loaded, name: str) -> dict:
    """The PLY vertex element's scalar columns as trimesh read them (a
    structured array for binary files, a dict of columns for ASCII ones),
    name -> 1D numeric array; a column that is not one number per vertex
    (a list property, a mangled file) is a SlimInputError."""
    meta = getattr(loaded, "metadata", None)
    raw = meta.get("_ply_raw", {}) if isinstance(meta, dict) else {}
    vertex = raw.get("vertex", {}) if isinstance(raw, dict) else {}
    data = vertex.get("data") if isinstance(vertex, dict) else None
    if isinstance(data, dict):
        columns = dict(data)
    else:
        names = getattr(getattr(data, "dtype", None), "names", None) or ()
        columns = {k: data[k] for k in names}
    wanted = {"nx", "ny", "nz"}.union(*_PLY_COLOR_NAMES)
    out = {}
    for key in wanted & set(columns):
        try:
            column = np.asarray(columns[key])
        except ValueError:  # ragged rows
            column = np.zeros((0, 2))
        if column.dtype.kind not in "iuf" or column.ndim == 0 or column.size != len(column):
            raise SlimInputError(f"{name}: PLY vertex property {key!r} is not one number per vertex")
        out[key] = column.reshape(-1)
    return out


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
              "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
              "double": 8, "float64": 8}


def _check_ply_header(p: Path, size: int) -> None:
    """Reject PLY files whose header is malformed or whose element counts
    cannot fit in the file, before trimesh allocates anything."""
    name = os.fspath(p)
    with open(p, "rb") as fh:
        head = fh.read(min(size, 1 << 16))
    if not head.startswith(b"ply"):
        raise SlimInputError(f"{name}: not a PLY file (no 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise SlimInputError(f"{name}: PLY header has no end_header (truncated or not PLY)")
    try:
        header = head[:end].decode("ascii")
    except UnicodeDecodeError:
        raise SlimInputError(f"{name}: PLY header is not ASCII") from None
    fmt = re.search(r"^format\s+(\S+)", header, re.M)
    if not fmt or fmt.group(1) not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise SlimInputError(f"{name}: PLY header has no valid format line")
    # Per element: count x (fixed record size or minimum list record size).
    elements = re.findall(r"^element\s+(\S+)\s+(\d+)", header, re.M)
    try:
        sizes = _element_record_sizes(header)
    except SlimInputError as exc:
        raise SlimInputError(f"{name}: {exc}") from None
    body = size - (end + len(b"end_header") + 1)
    if fmt.group(1) == "ascii":
        # Each value takes at least one byte (a digit or a separator).
        need = sum(int(count) * max(1, n_props) for (_, count), (_, n_props) in zip(elements, sizes))
    else:
        need = sum(int(count) * rec for (_, count), (rec, _) in zip(elements, sizes))
    if need > body:
        raise SlimInputError(f"{name}: PLY header promises more data ({need} bytes) than the file holds ({body})")


def _element_record_sizes(header: str) -> list[tuple[int, int]]:
    """(minimum binary record size, number of properties) per element."""
    out: list[list[int]] = []
    for line in header.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise SlimInputError(f"bad PLY element line {line.strip()!r}")
            out.append([0, 0])
        elif parts[0] == "property" and out:
            out[-1][1] += 1
            if len(parts) >= 3 and parts[1] == "list":
                out[-1][0] += _PLY_SIZES.get(parts[2], 1)  # the count; the list may be empty
            elif len(parts) >= 3 and parts[1] in _PLY_SIZES:
                out[-1][0] += _PLY_SIZES[parts[1]]
            else:
                raise SlimInputError(f"bad PLY property line {line.strip()!r}")
    return [(a, b) for a, b in out]


# --------------------------------------------------------------------- text
def _read_text_points(p: Path, size: int):
    """XYZ / PTS text: one point per line, x y z [then more columns].  A
    leading count line (PTS) and '#', '//' comment lines are skipped; the
    columns after x y z are read as scan_stream.split_text_columns says
    (normals when unit length, then colours)."""
    name = os.fspath(p)
    if size > MAX_TEXT_BYTES:
        raise SlimInputError(f"{name}: text scan is {size} bytes, more than the {MAX_TEXT_BYTES} this reader takes")
    raw = p.read_bytes()
    if b"\x00" in raw[:4096]:
        raise SlimInputError(f"{name}: not a text point file (binary bytes)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        try:
            text = raw.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes anything
            raise SlimInputError(f"{name}: not a text point file") from None
    lines = [ln for ln in text.replace(",", " ").replace(";", " ").splitlines()
             if ln.strip() and not ln.lstrip().startswith(("#", "//"))]
    if not lines:
        raise SlimInputError(f"{name}: the file holds no points")
    first = lines[0].split()
    if len(first) == 1 and len(lines) > 1:  # PTS count line
        lines = lines[1:]
    ncol = len(lines[0].split())
    if ncol < 3:
        raise SlimInputError(f"{name}: line 1 has {ncol} column(s); a point needs x y z")
    widths = np.fromiter((len(ln.split()) for ln in lines), dtype=np.int64, count=len(lines))
    bad = np.flatnonzero(widths != ncol)
    if bad.size:
        raise SlimInputError(f"{name}: point line {bad[0] + 1} has {widths[bad[0]]} columns, expected {ncol}")
    try:
        values = np.array(" ".join(lines).split(), dtype=np.float64).reshape(len(lines), ncol)
    except ValueError:
        raise SlimInputError(f"{name}: a point line holds something that is not a number") from None
    from .scan_stream import split_text_columns

    return split_text_columns(values)


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else type(exc).__name__
    return msg[:200]


def normals_from_mesh(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (zero for unreferenced vertices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    out = np.zeros_like(v)
    for corner in range(3):
        np.add.at(out, f[:, corner], fn)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 0, out / np.where(length > 0, length, 1.0), 0.0)
