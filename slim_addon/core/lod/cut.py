"""Per-frame level-of-detail cut and view-frustum culling (paper section 3.4).

The cut descends the hierarchy from the roots, one level at a time with
whole-level numpy operations over a breadth-first layout (hierarchy.py):

- a node whose *subtree bound* lies outside one of the six frustum planes is
  dropped with its whole subtree; a bound entirely inside all six marks the
  subtree as inside, and its descendants skip the plane tests;
- a node stops the descent (it is drawn) when it is a leaf, or when its
  projected size is below the pixel threshold: in mode 'error' (default) the
  size is the node's stored fit error, in mode 'radius' its support radius.
  A stopped node is drawn only if its own support sphere passes the planes.
- an inner node stops only when it also (mode 'error') projects its error
  divided by the grazing bound of its normal cone below the threshold and
  keeps its normals within the normal bound of its leaves' (shading.py),
  and costs no more than its leaves by the cost model (node_costs).

Projected size in pixels of a length s at the node:
    perspective  s * k / max(depth - r, near),   orthographic  s * k,
with k = max(W/2 * P[0,0], H/2 * P[1,1]) and depth - r the nearest depth of
the node's sphere (clamped at the near plane).  A model-view matrix with
scale (a Blender object's matrix_world) scales lengths by at most its largest
singular value, which is applied to radii and errors.

With LOD off the cut is the visible leaves (still culled).  Models whose
errors are all zero (files without fit errors) fall back to mode 'radius'.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..render.camera import Camera
from ..errors import SlimInputError
from .hierarchy import FlatHierarchy, expand_ranges, flatten_hierarchy
from .shading import NodeShading, node_shading
from ..defaults import LOD_ERROR_PIXELS, LOD_RADIUS_PIXELS
from ..model import SlimModel

LOD_MODES = ("error", "radius")
# Thresholds (pixels) used when none is given: core/defaults.py owns them and says why.
DEFAULT_ERROR_PIXELS = LOD_ERROR_PIXELS
DEFAULT_RADIUS_PIXELS = LOD_RADIUS_PIXELS


@dataclass(frozen=True)
class LodSettings:
    enabled: bool = True
    mode: str = "error"  # 'error' | 'radius'
    pixels: float | None = None  # threshold; None: the mode's default
    cull: bool = True  # view-frustum culling
    # Mode 'error': a coarse node stands in only where its normals stay within
    # this many degrees of the leaves' (None: NORMAL_DEVIATION_DEG; math.inf: no shading bound).
    normal_degrees: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in LOD_MODES:
            raise SlimInputError(f"LOD mode must be one of {LOD_MODES}, got {self.mode!r}")
        if self.normal_degrees is not None:
            a = float(self.normal_degrees)
            if not a > 0:  # inf allowed
                raise SlimInputError(f"LOD normal bound must be > 0 degrees, got {self.normal_degrees!r}")
            object.__setattr__(self, "normal_degrees", a)
        if self.pixels is not None:
            p = float(self.pixels)
            if not (math.isfinite(p) and p > 0):
                raise SlimInputError(f"LOD threshold must be a finite number of pixels > 0, got {self.pixels!r}")
            object.__setattr__(self, "pixels", p)

    @property
    def threshold(self) -> float:
        if self.pixels is not None:
            return self.pixels
        return DEFAULT_ERROR_PIXELS if self.mode == "error" else DEFAULT_RADIUS_PIXELS


@dataclass(frozen=True)
class ViewSpec:
    """What the cut needs of a view: model->view and projection matrices
    (OpenGL conventions, camera looking down -z) and the viewport in pixels."""

    model_view: np.ndarray
    projection: np.ndarray
    width: int
    height: int
    perspective: bool

    def __post_init__(self) -> None:
        for name in ("model_view", "projection"):
            m = np.array(getattr(self, name), dtype=np.float64)
            if m.shape != (4, 4) or not np.all(np.isfinite(m)):
                raise SlimInputError(f"view '{name}' must be a finite 4x4 matrix")
            m.setflags(write=False)
            object.__setattr__(self, name, m)
        w, h = int(self.width), int(self.height)
        if w < 1 or h < 1:
            raise SlimInputError(f"viewport must be at least 1x1 pixels, got {self.width}x{self.height}")
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "perspective", bool(self.perspective))

    @classmethod
    def from_camera(cls, camera: Camera, model_matrix: np.ndarray | None = None) -> "ViewSpec":
        mv = camera.view_matrix()
        if model_matrix is not None:
            mv = mv @ np.asarray(model_matrix, dtype=np.float64)
        return cls(mv, camera.projection_matrix(), camera.width, camera.height, camera.is_perspective)

    def key(self) -> tuple:
        return (self.model_view.tobytes(), self.projection.tobytes(), self.width, self.height, self.perspective)

    def frustum_planes(self) -> np.ndarray:
        """(6, 4) planes in model coordinates, a . (x, 1) = signed distance in
        view units (>= 0 inside): left, right, bottom, top, near, far."""
        p = self.projection
        rows = np.array([p[3] + p[0], p[3] - p[0], p[3] + p[1], p[3] - p[1], p[3] + p[2], p[3] - p[2]])
        norms = np.linalg.norm(rows[:, :3], axis=1)
        if norms[5] == 0 and np.all(norms[:5] > 0):
            # far / near beyond 1 / eps: the matrix no longer holds its far
            # plane (p[2, 2] rounds to -1); there is nothing to cull by.
            rows[5], norms[5] = (0.0, 0.0, 0.0, 1e300), 1.0
        if np.any(norms == 0):
            raise SlimInputError("projection matrix has a degenerate frustum plane")
        return (rows / norms[:, None]) @ self.model_view

    def near_depth(self) -> float:
        """Near-plane distance of an OpenGL perspective projection."""
        p = self.projection
        near = p[2, 3] / (p[2, 2] - 1.0) if p[2, 2] != 1.0 else 0.0
        return float(near) if near > 0 and math.isfinite(near) else 1e-9

    def pixels_per_unit(self) -> float:
        """Pixels per view unit at depth 1 (perspective) or anywhere (ortho)."""
        p = self.projection
        return float(max(0.5 * self.width * abs(p[0, 0]), 0.5 * self.height * abs(p[1, 1])))

    def length_scale(self) -> float:
        """Largest factor by which model_view stretches lengths."""
        m = self.model_view[:3, :3]
        gram = m.T @ m
        scale2 = float(np.trace(gram)) / 3.0
        gram[np.diag_indices(3)] -= scale2
        if np.abs(gram).max() <= 1e-12 * scale2:
            return math.sqrt(scale2)  # rotation times uniform scale (views, most objects)
        return float(np.linalg.norm(m, 2))


@dataclass
class CutResult:
    node_ids: np.ndarray  # (k,) int64 original node ids to draw, read-only, unique
    visited: int  # nodes whose bound or size was tested
    culled: int  # subtrees dropped by the frustum planes
    cut_ms: float  # time of the descent that produced these ids (per frame)
    mode: str  # the mode actually used ('radius' when the model has no errors)
    cached: bool = False  # returned from the cache, nothing recomputed
    frozen: bool = False
    prepare_ms: float = 0.0  # one-off hierarchy layout, when this cut built it

    @property
    def drawn(self) -> int:
        return int(len(self.node_ids))

    def stats(self) -> dict:
        return {"cut_nodes": self.drawn, "visited_nodes": self.visited, "culled_subtrees": self.culled,
                "cut_ms": self.cut_ms, "prepare_ms": self.prepare_ms, "lod_mode": self.mode,
                "cached": self.cached, "frozen": self.frozen}


@dataclass
class LodCutter:
    """The cut of one model, cached while view, settings and model version
    stay the same.  `frozen = True` keeps returning the last cut whatever the
    view (for inspecting a cut from elsewhere)."""

    model: SlimModel
    version: object = 0
    frozen: bool = False
    _flat: FlatHierarchy | None = field(default=None, init=False, repr=False)
    _table: "_NodeColumns | None" = field(default=None, init=False, repr=False)
    _last_key: tuple | None = field(default=None, init=False, repr=False)
    _last: CutResult | None = field(default=None, init=False, repr=False)

    def clear_cache(self) -> None:
        """Forget the last cut (the next one is computed afresh)."""
        self._last_key = self._last = None

    def update(self, model: SlimModel, version: object = 0) -> None:
        """Point the cutter at a (possibly edited) model; the hierarchy is
        rebuilt when the model object or its version changed."""
        if model is not self.model or version != self.version:
            self.model, self.version = model, version
            self._flat = self._table = None
            self._last_key = self._last = None

    @property
    def flat(self) -> FlatHierarchy:
        if self._flat is None:
            self._flat = flatten_hierarchy(self.model)
            self._table = _NodeColumns(self._flat)
        return self._flat

    def cut(self, view: ViewSpec | Camera, settings: LodSettings | None = None) -> CutResult:
        if isinstance(view, Camera):
            view = ViewSpec.from_camera(view)
        settings = settings or LodSettings()
        if self.frozen and self._last is not None:
            return replace(self._last, cached=True, frozen=True)
        key = (view.key(), settings, self.version, id(self.model))
        if key == self._last_key and self._last is not None:
            return replace(self._last, cached=True, frozen=self.frozen)
        start = time.perf_counter()
        prepared = self._flat is None
        flat = self.flat
        prepare_ms = (time.perf_counter() - start) * 1e3 if prepared else 0.0
        if settings.enabled and settings.mode == "error" and flat.has_errors and self._table.shading is None:
            start = time.perf_counter()
            self._table.ensure_shading(flat, self.model)  # normal figures, once per model version
            prepare_ms += (time.perf_counter() - start) * 1e3
        start = time.perf_counter()
        ids, visited, culled, mode = _descend(flat, self._table, view, settings)
        if not flat.identity_order:
            ids = flat.order[ids]
        ids.setflags(write=False)
        result = CutResult(ids, visited, culled, (time.perf_counter() - start) * 1e3, mode,
                           frozen=self.frozen, prepare_ms=prepare_ms)
        self._last_key, self._last = key, result
        return result


def lod_cut(model: SlimModel, view: ViewSpec | Camera, settings: LodSettings | None = None) -> CutResult:
    """One-off cut (builds the flattened hierarchy each call: keep a
    LodCutter across frames instead)."""
    return LodCutter(model).cut(view, settings)


# ---------------------------------------------------------------- the descent
# ------------------------------------------------------------ the cost model
# Relative fragment cost of one quad pixel by the node's degree (degree 1 =
# 1), and the fixed cost of one drawn node (vertex work, setup, its slot in
# the instance stream) in degree-1 quad pixels.  Measured once with the GPU
# passes on Mesa llvmpipe (2 cores, shared machine) by
# `python -m bench.lod --degree-cost` (flat sheets of one degree whose quads
# cover the same screen area; see bench/lod.py degree_cost).  They only
# rank nodes against the leaves they stand for, so their order of magnitude
# is what matters; rerun that script after a shader change.  Two runs on
# 2026-12-18 gave 1.35 / 7.0 / 560 (load 3.6) and 4.2 / 13.9 / 910 (load
# 7): the quieter run is kept, rounded.
DEGREE_PIXEL_COST = {1: 1.0, 2: 1.35, 3: 7.0}
NODE_COST_PIXELS = 560.0
# Shading bound: a coarse node stands in for its subtree only where its
# normals stay within this angle (degrees) of the leaves' at the sampled
# points (shading.py); below 2 degrees so that pixels between samples stay
# under the 2-degree figure that bench/lod.py and bench/report.py report.
NORMAL_DEVIATION_DEG = 1.5


def quad_pixels(view: ViewSpec, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Screen area (pixels) of each node's quad by the cost model: a square
    of side 2 r projected at the nearest depth of its sphere (clamped at the
    near plane), not clipped to the viewport."""
    side = 2.0 * view.pixels_per_unit() * view.length_scale() * np.asarray(radii, dtype=np.float64)
    if view.perspective:
        depth = np.asarray(centers, dtype=np.float64) @ -view.model_view[2, :3] - view.model_view[2, 3]
        side = side / np.maximum(depth - view.length_scale() * radii, view.near_depth())
    return side * side


def node_costs(view: ViewSpec, centers: np.ndarray, radii: np.ndarray, degrees: np.ndarray) -> np.ndarray:
    """Cost of drawing each node by the model (degree-1 quad pixels)."""
    factor = np.array([0.0, DEGREE_PIXEL_COST[1], DEGREE_PIXEL_COST[2], DEGREE_PIXEL_COST[3]])
    return NODE_COST_PIXELS + factor[np.asarray(degrees, dtype=np.int64)] * quad_pixels(view, centers, radii)


class _NodeColumns:
    """Per-node columns in bfs order, each contiguous: a level visited whole
    is read as slices, a partial one gathers only the columns it needs.
    (Explicit column arithmetic is ~3x faster than a BLAS product here.)

    own_cost = f(degree) r^2 and leaf_cost = its sum over the subtree's
    leaves, leaf_n their count: the cost model without the view's factor."""

    def __init__(self, flat: FlatHierarchy) -> None:
        c = np.ascontiguousarray(flat.centers.T)
        self.x, self.y, self.z = c[0], c[1], c[2]
        self.radius = flat.radii
        self.error = flat.errors
        self.bound = flat.bound_radii
        self.leaf = flat.child_count == 0
        factor = np.array([0.0, DEGREE_PIXEL_COST[1], DEGREE_PIXEL_COST[2], DEGREE_PIXEL_COST[3]])
        degrees = flat.degrees if flat.degrees is not None else np.full(flat.node_count, 3)
        self.own_cost = factor[degrees.astype(np.int64)] * flat.radii ** 2
        running = np.zeros(len(flat.leaf_order) + 1)
        np.cumsum(self.own_cost[flat.leaf_order], out=running[1:])
        self.leaf_cost = running[flat.leaf_hi] - running[flat.leaf_lo]
        self.leaf_n = (flat.leaf_hi - flat.leaf_lo).astype(np.float64)
        self.shading: NodeShading | None = None

    def ensure_shading(self, flat: FlatHierarchy, model: SlimModel) -> None:
        if self.shading is not None:
            return
        self.shading = node_shading(flat, model)
        self.deviation = self.shading.deviation_deg
        a = np.ascontiguousarray(self.shading.axis.T)
        self.ax, self.ay, self.az = a[0], a[1], a[2]
        self.cone = np.radians(self.shading.cone_deg)

    def get(self, names: tuple[str, ...], ids: np.ndarray | None, lo: int = 0, hi: int = 0):
        if ids is None:
            return [getattr(self, n)[lo:hi] for n in names]
        return [np.take(getattr(self, n), ids) for n in names]


class _Frame:
    """The per-frame constants of the tests in the module doc."""

    def __init__(self, view: ViewSpec, settings: LodSettings, mode: str) -> None:
        self.sigma = view.length_scale()
        self.planes = view.frustum_planes()
        self.depth_row = -view.model_view[2]  # depth = depth_row . (x, 1)
        self.size_name = "error" if mode == "error" else "radius"
        self.shading = mode == "error"
        self.normal_limit = NORMAL_DEVIATION_DEG if settings.normal_degrees is None else settings.normal_degrees
        # size (model units) -> pixels / threshold; perspective divides by depth.
        self.size_scale = view.pixels_per_unit() * self.sigma / settings.threshold
        # r^2 -> quad pixels (perspective: divided by depth^2)
        self.area_scale = (2.0 * view.pixels_per_unit() * self.sigma) ** 2
        self.near = view.near_depth() if view.perspective else None
        self.lod = settings.enabled
        try:
            inv = np.linalg.inv(view.model_view)
        except np.linalg.LinAlgError:  # a flattened object (zero scale): the nearest fit
            inv = np.linalg.pinv(view.model_view)
        if view.perspective:
            self.eye = inv[:3, 3] / inv[3, 3]  # the camera in model coordinates
        else:
            toward = inv[:3, :3] @ np.array([0.0, 0.0, 1.0])
            self.eye, self.toward = None, toward / max(np.linalg.norm(toward), 1e-300)

    def nearest_plane(self, x, y, z) -> np.ndarray:
        """Smallest signed distance (view units) to the six planes."""
        out = None
        for a, b, c, d in self.planes:
            dist = a * x + b * y + c * z + d
            out = dist if out is None else np.minimum(out, dist, out=out)
        return out

    def columns(self, straddle: bool) -> tuple[str, ...]:
        names = ("x", "y", "z", "radius", self.size_name, "bound", "own_cost", "leaf_cost", "leaf_n")
        if self.shading:
            names += ("deviation", "ax", "ay", "az", "cone")
        return names + (("leaf",) if straddle else ())

    def grazing(self, col: dict) -> np.ndarray:
        """Lower bound of |cos| between the view ray and the normals of the
        node's cone over its support: a normal offset e moves the hit along
        the ray (and in depth) by up to e / |cos|."""
        if self.eye is None:
            vx, vy, vz = (np.full(col["x"].shape, t) for t in self.toward)
            spread = 0.0
        else:
            vx, vy, vz = self.eye[0] - col["x"], self.eye[1] - col["y"], self.eye[2] - col["z"]
            dist = np.maximum(np.sqrt(vx * vx + vy * vy + vz * vz), 1e-300)
            vx, vy, vz = vx / dist, vy / dist, vz / dist
            spread = np.arcsin(np.minimum(col["radius"] / dist, 1.0))  # the rays' spread over the node
        cos = np.clip(vx * col["ax"] + vy * col["ay"] + vz * col["az"], -1.0, 1.0)
        margin = np.abs(0.5 * math.pi - np.arccos(cos)) - col["cone"] - spread
        return np.sin(np.maximum(margin, 0.0))

    def stops(self, col: dict, leaf) -> np.ndarray:
        """Leaves always stop (leaf None: there are none); with LOD also nodes
        that (a) project below the threshold (in mode 'error' the error
        along the view ray, divided by the grazing bound), (b) cost less by
        the cost model than the leaves they stand for, those taken at the
        far side of the subtree's bound, and (c) in mode 'error' keep their
        normals within NORMAL_DEVIATION_DEG of the leaves'."""
        if not self.lod:
            return leaf
        scaled = col[self.size_name] * self.size_scale
        if self.near is None:  # orthographic: sizes in pixels do not depend on depth
            near_depth = far_depth = 1.0
        else:
            a, b, c, d = self.depth_row
            depth = a * col["x"] + b * col["y"] + c * col["z"] + d
            near_depth = np.maximum(depth - self.sigma * col["radius"], self.near)
            far_depth = np.maximum(depth + self.sigma * col["bound"], self.near)
        if self.shading:
            small = scaled < near_depth * self.grazing(col)
            small &= col["deviation"] <= self.normal_limit
        else:
            small = scaled < near_depth
        own = NODE_COST_PIXELS + col["own_cost"] * (self.area_scale / (near_depth * near_depth))
        leaves = NODE_COST_PIXELS * col["leaf_n"] + col["leaf_cost"] * (self.area_scale / (far_depth * far_depth))
        small &= own <= leaves
        return small if leaf is None else np.logical_or(small, leaf, out=small)


def _descend(flat: FlatHierarchy, table: _NodeColumns, view: ViewSpec, settings: LodSettings):
    if flat.node_count == 0:
        return np.zeros(0, dtype=np.int64), 0, 0, settings.mode
    mode = settings.mode
    if mode == "error" and not flat.has_errors:
        mode = "radius"  # no fit errors stored: use the support size
    frame = _Frame(view, settings, mode)
    lod, sigma = settings.enabled, frame.sigma

    empty = np.zeros(0, dtype=np.int64)
    roots = np.arange(flat.level_start[0], flat.level_start[1], dtype=np.int64)
    straddle, inside = (roots, empty) if settings.cull else (empty, roots)
    drawn: list[np.ndarray] = []
    whole_subtrees: list[np.ndarray] = []  # LOD off: inside subtrees give all their leaves
    visited = culled = 0
    for level in range(flat.depth):
        branching = int(flat.uniform_branching[level])
        lo, hi = int(flat.level_start[level]), int(flat.level_start[level + 1])
        next_straddle, next_inside = [], []
        if straddle.size:
            visited += straddle.size
            names = frame.columns(True) if lod else ("x", "y", "z", "radius", "bound", "leaf")
            col = dict(zip(names, table.get(names, straddle)))
            x, y, z, radius, bound, leaf = (col[k] for k in ("x", "y", "z", "radius", "bound", "leaf"))
            nearest = frame.nearest_plane(x, y, z)
            out = nearest < -sigma * bound
            culled += int(np.count_nonzero(out))
            stop = frame.stops(col, leaf)
            drawn.append(straddle[stop & (nearest >= -sigma * radius)])
            go = ~(stop | out)
            fully = nearest >= sigma * bound
            if lod:
                next_inside.append(_children(flat, straddle[go & fully], branching))
            else:
                whole_subtrees.append(straddle[go & fully])
            next_straddle.append(_children(flat, straddle[go & ~fully], branching))
        if inside.size:
            if not lod:
                whole_subtrees.append(inside)
            elif flat.leaf_levels[level]:  # nothing to test: leaves always stop
                visited += inside.size
                drawn.append(inside)
            else:
                visited += inside.size
                whole = inside.size == hi - lo  # the whole level (full views): slices, no gathers
                if whole:
                    inside = np.arange(lo, hi, dtype=np.int64)
                names = frame.columns(bool(flat.mixed_levels[level]))
                col = dict(zip(names, table.get(names, None if whole else inside, lo, hi)))
                stop = frame.stops(col, col.get("leaf"))
                drawn.append(inside[stop])
                go = inside[~stop]
                if whole and branching and go.size == inside.size:  # all expanded: the next level
                    next_inside.append(np.arange(hi, hi + branching * go.size, dtype=np.int64))
                else:
                    next_inside.append(_children(flat, go, branching))
        straddle = _join(next_straddle)
        inside = _join(next_inside)
        if not (straddle.size or inside.size):
            break
    if whole_subtrees:
        heads = np.concatenate(whole_subtrees)
        first = flat.leaf_lo[heads]
        drawn.append(flat.leaf_order[expand_ranges(first, flat.leaf_hi[heads] - first)])
    return _join(drawn), visited, culled, mode


def _join(parts: list[np.ndarray]) -> np.ndarray:
    parts = [p for p in parts if p.size]
    if not parts:
        return np.zeros(0, dtype=np.int64)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _children(flat: FlatHierarchy, nodes: np.ndarray, branching: int) -> np.ndarray:
    """Children (bfs indices) of internal nodes."""
    if not nodes.size:
        return nodes
    first = flat.first_child[nodes]
    if branching:
        return (first[:, None] + np.arange(branching)).ravel()
    return expand_ranges(first, flat.child_count[nodes])

