"""Crop a SLIM model to a region: keep (or remove) the part of the surface
whose supports meet an oriented box or a closed triangle mesh.

Scans come with floors, tripods and stray fragments; a crop is how they go.
The decision is made on the leaves (the nodes the renderer draws): a leaf is
"in" when its support sphere meets the region, that is its centre is inside
the region or within its radius of the region's boundary.  keep_inside=True
keeps the leaves that are in, keep_inside=False the leaves that are not, so
the two modes split the leaves exactly.  Every ancestor of a kept leaf is
kept with its fitted coefficients and error (an LOD cut still finds it);
interior nodes left without a kept descendant go, since their surface is
drawn by those leaves.  Node order (parent before child) and the parent
links are kept through SlimModel.subset.

Regions (both in model space):
- BoxRegion(matrix): the 4x4 affine matrix maps the unit cube [-1, 1]^3 to
  the box (a Blender object's bound box, or the 3D cursor's box).  A box
  with orthogonal axes is tested exactly in its own frame; a sheared one
  (a non-uniformly scaled parent) is tested as its 12-triangle mesh.
- MeshRegion(vertices, faces): a closed triangle mesh.  Inside is the
  parity of a ray's crossings (either orientation), the boundary distance
  the exact point-triangle distance; both test only the triangles a uniform
  grid puts near each node, vectorised over blocks of (node, triangle) pairs.

Pure numpy, float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SlimInputError
from .slim_model import SlimModel

# (node, triangle) pairs per block of the mesh tests: bounds the temporaries
# (a dozen (pairs, 3) float64 arrays, under ~100 MiB) whatever the sizes.
_PAIRS_PER_BLOCK = 1 << 18
# Column dot products below this (relative) count as orthogonal box axes.
_ORTHOGONAL_TOL = 1e-9
# Box corners of the unit cube and its 12 triangles (outward, counter-clockwise).
_CUBE_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
_CUBE_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)


# ------------------------------------------------------------------ regions
@dataclass(frozen=True)
class BoxRegion:
    """An oriented box: `matrix` maps [-1, 1]^3 to model space."""

    matrix: np.ndarray

    def __post_init__(self):
        try:
            m = np.array(self.matrix, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise SlimInputError(f"crop box: the matrix is not numbers ({exc})") from None
        if m.shape != (4, 4):
            raise SlimInputError(f"crop box: the matrix must be 4x4, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise SlimInputError("crop box: the matrix has non-finite entries")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)):
            raise SlimInputError(f"crop box: the matrix's last row must be (0, 0, 0, 1), got {m[3].tolist()}")
        axes = m[:3, :3]
        lengths = np.linalg.norm(axes, axis=0)
        if np.any(lengths <= 0) or abs(np.linalg.det(axes)) <= 1e-12 * float(np.prod(lengths)):
            raise SlimInputError("crop box: the box is flat (a zero or degenerate size); "
                                 "give it a size along every axis")
        object.__setattr__(self, "matrix", m)

    @classmethod
    def from_center_size(cls, center, size, rotation=None) -> "BoxRegion":
        """An axis-aligned box (or rotated by the 3x3 `rotation`) of full
        side lengths `size` around `center`."""
        c = np.asarray(center, dtype=np.float64).reshape(3)
        s = np.asarray(size, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(s)) and np.all(s > 0)):
            raise SlimInputError(f"crop box: every size must be finite and > 0, got {s.tolist()}")
        r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        m = np.eye(4)
        m[:3, :3] = r * (0.5 * s)[None, :]
        m[:3, 3] = c
        return cls(m)

    def transformed(self, matrix) -> "BoxRegion":
        """The box under the 4x4 `matrix` (e.g. world to model space)."""
        return BoxRegion(np.asarray(matrix, dtype=np.float64) @ self.matrix)

    def as_mesh(self) -> "MeshRegion":
        corners = _CUBE_CORNERS @ self.matrix[:3, :3].T + self.matrix[:3, 3]
        faces = _CUBE_FACES if np.linalg.det(self.matrix[:3, :3]) > 0 else _CUBE_FACES[:, ::-1]
        return MeshRegion(corners, faces)

    def describe(self) -> dict:
        return {"type": "box", "matrix": self.matrix.tolist()}

    def meets(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        axes = self.matrix[:3, :3]
        half = np.linalg.norm(axes, axis=0)
        unit = axes / half
        gram = unit.T @ unit - np.eye(3)
        if np.abs(gram).max() > _ORTHOGONAL_TOL:
            return self.as_mesh().meets(centers, radii)
        local = (centers - self.matrix[:3, 3]) @ unit  # coordinates along the box's axes
        outside = np.maximum(np.abs(local) - half, 0.0)
        return np.einsum("ij,ij->i", outside, outside) <= radii * radii


@dataclass(frozen=True)
class MeshRegion:
    """A closed triangle mesh (vertices (V, 3), faces (F, 3))."""

    vertices: np.ndarray
    faces: np.ndarray
    lo: np.ndarray = field(init=False, repr=False)
    hi: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        try:
            v = np.array(self.vertices, dtype=np.float64)
            f = np.asarray(self.faces)
        except (TypeError, ValueError) as exc:
            raise SlimInputError(f"crop mesh: the arrays are not numbers ({exc})") from None
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
            raise SlimInputError(f"crop mesh: needs (V, 3) vertices, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise SlimInputError("crop mesh: a vertex is not finite")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
            raise SlimInputError(f"crop mesh: needs (F, 3) integer triangles, got {f.shape} {f.dtype}")
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise SlimInputError(f"crop mesh: a face names a vertex outside 0..{len(v) - 1}")
        open_edges = _open_edge_count(f)
        if open_edges:
            raise SlimInputError(f"crop mesh: the mesh is not closed ({open_edges} edges are not shared by "
                                 "exactly two triangles); a crop region needs an inside")
        tri = v[f]
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
        scale = float(np.ptp(v, axis=0).max())
        if not abs(volume) > 1e-12 * scale ** 3:
            raise SlimInputError("crop mesh: the mesh encloses no volume")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "lo", v.min(axis=0))
        object.__setattr__(self, "hi", v.max(axis=0))

    def transformed(self, matrix) -> "MeshRegion":
        m = np.asarray(matrix, dtype=np.float64)
        return MeshRegion(self.vertices @ m[:3, :3].T + m[:3, 3], self.faces)

    def describe(self) -> dict:
        return {"type": "mesh", "vertices": len(self.vertices), "triangles": len(self.faces),
                "bounds": [self.lo.tolist(), self.hi.tolist()]}

    def meets(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        out = np.zeros(len(centers), dtype=bool)
        # Spheres that miss the mesh's bounding box miss the mesh.
        near = np.all((centers + radii[:, None] >= self.lo) & (centers - radii[:, None] <= self.hi), axis=1)
        idx = np.flatnonzero(near)
        if idx.size == 0:
            return out
        p, r = centers[idx], radii[idx]
        hit = inside_mesh(p, self.vertices, self.faces)
        rest = np.flatnonzero(~hit)
        if rest.size:
            hit[rest] = _near_surface(p[rest], r[rest], self.vertices[self.faces])
        out[idx] = hit
        return out


def _open_edge_count(faces: np.ndarray) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0] * (int(faces.max()) + 1) + e[:, 1], return_counts=True)
    return int(np.count_nonzero(counts != 2))


# ------------------------------------------------- grid-pruned mesh queries
class _Grid:
    """Boxes (triangles' bounds) binned in a k-dimensional uniform grid, as
    CSR (cell -> box ids): a point meets only the boxes of its own cell."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, cells_per_axis: np.ndarray):
        self.origin = lo.min(axis=0)
        span = np.maximum(hi.max(axis=0) - self.origin, 1e-300)
        self.dims = np.maximum(np.asarray(cells_per_axis, dtype=np.int64), 1)
        self.cell = span / self.dims
        i0, i1 = self._cell_of(lo), self._cell_of(hi)
        ext = i1 - i0 + 1
        per_box = np.prod(ext, axis=1)
        box = np.repeat(np.arange(len(lo)), per_box)
        rank = np.arange(len(box)) - np.repeat(np.cumsum(per_box) - per_box, per_box)
        coords = np.empty((len(box), lo.shape[1]), dtype=np.int64)
        for d in range(lo.shape[1] - 1, -1, -1):  # rank -> offsets inside the box's cell range
            coords[:, d] = i0[box, d] + rank % ext[box, d]
            rank = rank // ext[box, d]
        lin = np.ravel_multi_index(tuple(coords.T), tuple(self.dims))
        order = np.argsort(lin, kind="stable")
        self.boxes = box[order]
        self.offsets = np.searchsorted(lin[order], np.arange(int(np.prod(self.dims)) + 1))

    def _cell_of(self, x: np.ndarray) -> np.ndarray:
        return np.clip(np.floor((x - self.origin) / self.cell).astype(np.int64), 0, self.dims - 1)

    def pairs(self, points: np.ndarray):
        """Blocks of (point ids, box ids) pairs, each about _PAIRS_PER_BLOCK long."""
        lin = np.ravel_multi_index(tuple(self._cell_of(points).T), tuple(self.dims))
        start, count = self.offsets[lin], self.offsets[lin + 1] - self.offsets[lin]
        ends = np.cumsum(count)
        first = 0
        while first < len(points):  # blocks of points, vectorised inside
            last = int(np.searchsorted(ends, (ends[first - 1] if first else 0) + _PAIRS_PER_BLOCK, "right"))
            last = max(last, first + 1)
            c = count[first:last]
            pid = np.repeat(np.arange(first, last), c)
            rank = np.arange(len(pid)) - np.repeat(np.cumsum(c) - c, c)
            yield pid, self.boxes[start[pid] + rank]
            first = last


# A fixed, generic rotation for the parity rays: axis-aligned meshes and
# lattice-aligned node centres then almost never graze an edge or a vertex.
_RAY_FRAME = np.linalg.qr(np.array([[0.8017, -0.3311, 0.4977], [0.2793, 0.9341, 0.2214],
                                    [-0.5284, 0.1337, 0.8383]]))[0]


def inside_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(P,) bool: inside the closed mesh, by the parity of the crossings of a
    ray from each point (along a fixed generic direction), the triangles
    pruned by a 2D grid across the rays."""
    v = vertices @ _RAY_FRAME  # rays run along +x of this frame
    p = points @ _RAY_FRAME
    tri = v[faces]
    yz = tri[:, :, 1:]
    side = int(np.clip(2 * np.sqrt(len(faces)), 1, 1024))
    grid = _Grid(yz.min(axis=1), yz.max(axis=1), (side, side))
    crossings = np.zeros(len(p), dtype=np.int64)
    for pid, tid in grid.pairs(p[:, 1:]):
        q = p[pid]
        a, b, c = tri[tid, 0], tri[tid, 1], tri[tid, 2]
        # Signed areas of the point against each edge, in the (y, z) plane.
        e0 = _orient2(b, c, q)
        e1 = _orient2(c, a, q)
        e2 = _orient2(a, b, q)
        total = e0 + e1 + e2
        straddle = (((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))) & (total != 0)
        x = (e0 * a[:, 0] + e1 * b[:, 0] + e2 * c[:, 0]) / np.where(total != 0, total, 1.0)
        crossings += np.bincount(pid[straddle & (x > q[:, 0])], minlength=len(p))
    return crossings % 2 == 1


def _orient2(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> np.ndarray:
    return (b[:, 1] - a[:, 1]) * (q[:, 2] - a[:, 2]) - (b[:, 2] - a[:, 2]) * (q[:, 1] - a[:, 1])


def _near_surface(points: np.ndarray, radii: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(P,) bool: within its radius of some triangle; the triangles pruned by
    a 3D grid of their bounds grown by the largest radius."""
    grow = float(radii.max())
    lo, hi = tri.min(axis=1) - grow, tri.max(axis=1) + grow
    span = hi.max(axis=0) - lo.min(axis=0)
    dims = np.clip(np.ceil(span / max(grow, float(span.max()) / 64)), 1, 64)
    grid = _Grid(lo, hi, dims)
    out = np.zeros(len(points), dtype=bool)
    for pid, tid in grid.pairs(points):
        d2 = _squared_distance(points[pid], tri[tid])
        out[pid[d2 <= radii[pid] ** 2]] = True
    return out


def _squared_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Squared distance of each point to its paired triangle, (Q,)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    n = np.cross(ab, ac)
    nn = np.einsum("qi,qi->q", n, n)
    d00, d01, d11 = (np.einsum("qi,qi->q", x, y) for x, y in ((ab, ab), (ab, ac), (ac, ac)))
    d20, d21 = np.einsum("qi,qi->q", ap, ab), np.einsum("qi,qi->q", ap, ac)
    flat = nn > 0
    denom = np.where(flat, d00 * d11 - d01 * d01, 1.0)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    face = flat & (v >= 0) & (w >= 0) & (v + w <= 1)
    best = np.where(face, np.einsum("qi,qi->q", ap, n) ** 2 / np.where(flat, nn, 1.0), np.inf)
    for s, e in ((a, b), (b, c), (c, a)):  # the three edges (segments)
        se = e - s
        ll = np.einsum("qi,qi->q", se, se)
        t = np.clip(np.einsum("qi,qi->q", p - s, se) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
        d = s + t[:, None] * se - p
        best = np.minimum(best, np.einsum("qi,qi->q", d, d))
    return best


# --------------------------------------------------------------------- crop
@dataclass(frozen=True)
class CropReport:
    mode: str  # "keep" or "remove"
    region: dict
    nodes_before: int
    nodes_after: int
    leaves_before: int
    leaves_after: int

    def summary(self) -> str:
        verb = "kept the inside" if self.mode == "keep" else "removed the inside"
        return (f"crop ({self.region['type']}, {verb}): {self.nodes_after:,} of {self.nodes_before:,} nodes, "
                f"{self.leaves_after:,} of {self.leaves_before:,} leaves")

    def as_dict(self) -> dict:
        return {"mode": self.mode, "region": self.region, "nodes_before": self.nodes_before,
                "nodes_after": self.nodes_after, "leaves_before": self.leaves_before,
                "leaves_after": self.leaves_after}


def as_region(region):
    """A BoxRegion or MeshRegion; a bare 4x4 matrix is a box."""
    if isinstance(region, (BoxRegion, MeshRegion)):
        return region
    return BoxRegion(region)


def crop(model: SlimModel, region, *, keep_inside: bool = True) -> tuple[SlimModel, CropReport]:
    """The model cropped to `region` (see the module docstring) and a
    report; metadata["crop"] lists the crops applied, oldest first.
    SlimInputError when the region is malformed or nothing would be left."""
    region = as_region(region)
    model.validate()
    if model.node_count == 0:
        raise SlimInputError("crop: the model has no nodes")
    leaf = model.is_leaf
    leaf_ids = np.flatnonzero(leaf)
    hit = region.meets(model.centers[leaf_ids], model.radii[leaf_ids])
    chosen = leaf_ids[hit if keep_inside else ~hit]
    mode = "keep" if keep_inside else "remove"
    if chosen.size == 0:
        what = "no leaf support meets the region" if keep_inside else "every leaf support meets the region"
        raise SlimInputError(f"crop: nothing would be left ({what}); "
                             f"{'move or grow the region' if keep_inside else 'shrink the region or keep its inside'}")
    keep = np.zeros(model.node_count, dtype=bool)
    keep[chosen] = True
    front = chosen
    while front.size:  # one vectorised step per level: parents of the newly kept
        up = model.parents[front]
        up = np.unique(up[up >= 0])
        front = up[~keep[up]]
        keep[front] = True
    out = model.subset(keep)
    report = CropReport(mode, region.describe(), model.node_count, out.node_count,
                        int(leaf_ids.size), int(chosen.size))
    history = out.metadata.get("crop")
    out.metadata["crop"] = (list(history) if isinstance(history, list) else []) + [report.as_dict()]
    return out.validate(), report
