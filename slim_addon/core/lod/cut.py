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
from . import cost
from .shading import normal_deviation
from ..defaults import LOD_ERROR_PIXELS, LOD_NORMAL_DEGREES, LOD_RADIUS_PIXELS, LOD_WEIGH_COST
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
    # Shading bound: a node stands in for its subtree only where its normals
    # stay within this many degrees of its leaves' (shading.py); None: no bound.
    normal_degrees: float | None = LOD_NORMAL_DEGREES
    # Cost bound: a node stands in only where drawing it costs the GPU passes
    # no more than drawing its leaves (cost.py).
    weigh_cost: bool = LOD_WEIGH_COST

    def __post_init__(self) -> None:
        if self.mode not in LOD_MODES:
            raise SlimInputError(f"LOD mode must be one of {LOD_MODES}, got {self.mode!r}")
        if self.normal_degrees is not None:
            d = float(self.normal_degrees)
            if not (math.isfinite(d) and d >= 0):
                raise SlimInputError(f"LOD normal bound must be a finite angle >= 0 degrees or None, "
                                     f"got {self.normal_degrees!r}")
            object.__setattr__(self, "normal_degrees", None if d >= 180.0 else d)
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
    prepare_ms: float = 0.0  # one-off layout and shading figures, when this cut built them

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
            self._table = _NodeColumns(self._flat, self.model)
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
        if settings.enabled and settings.normal_degrees is not None and self._table._deviation is None:
            prepared = True
            self._table.deviation  # the shading figures, once per model (not a per-frame cost)
        prepare_ms = (time.perf_counter() - start) * 1e3 if prepared else 0.0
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
class _NodeColumns:
    """Per-node columns in bfs order, each contiguous: a level visited whole
    is read as slices, a partial one gathers only the columns it needs.
    (Explicit column arithmetic is ~3x faster than a BLAS product here.)"""

    def __init__(self, flat: FlatHierarchy, model: SlimModel) -> None:
        self._flat, self._model = flat, model
        self._deviation = None
        self._cost = None
        c = np.ascontiguousarray(flat.centers.T)
        self.x, self.y, self.z = c[0], c[1], c[2]
        self.radius = flat.radii
        self.error = flat.errors
        self.bound = flat.bound_radii
        self.leaf = flat.child_count == 0

    @property
    def deviation(self) -> np.ndarray:
        """Normal deviation per node (degrees, shading.py), computed on first use."""
        if self._deviation is None:
            self._deviation = normal_deviation(self._flat, self._model)
        return self._deviation

    def _cost_rows(self) -> np.ndarray:
        """(6, N): each node's fixed and per-fragment cost and the leaf sums
        A, B, C, D (cost.py), on first use."""
        if self._cost is None:
            terms = cost.node_terms(self._model.degrees[self._flat.order])
            self._cost = np.vstack([terms, cost.leaf_sums(self._flat, terms)])
        return self._cost

    fixed_cost = property(lambda self: self._cost_rows()[0])
    fragment_cost = property(lambda self: self._cost_rows()[1])
    leaf_a = property(lambda self: self._cost_rows()[2])
    leaf_b = property(lambda self: self._cost_rows()[3])
    leaf_c = property(lambda self: self._cost_rows()[4])
    leaf_d = property(lambda self: self._cost_rows()[5])
    COST_COLUMNS = ("fixed_cost", "fragment_cost", "leaf_a", "leaf_b", "leaf_c", "leaf_d", "bound")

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
        # size (model units) -> pixels / threshold; perspective divides by depth.
        self.pixel_scale = view.pixels_per_unit() * self.sigma  # pixels per model unit at depth 1
        self.size_scale = self.pixel_scale / settings.threshold
        self.near = view.near_depth() if view.perspective else None
        self.lod = settings.enabled
        self.normal_degrees = settings.normal_degrees if settings.enabled else None
        self.weigh_cost = settings.enabled and settings.weigh_cost

    def nearest_plane(self, x, y, z) -> np.ndarray:
        """Smallest signed distance (view units) to the six planes."""
        out = None
        for a, b, c, d in self.planes:
            dist = a * x + b * y + c * z + d
            out = dist if out is None else np.minimum(out, dist, out=out)
        return out

    def stops(self, x, y, z, radius, size, leaf, clamp: bool = True, deviation=None, costs=None) -> np.ndarray:
        """Leaves always stop (leaf None: there are none); with LOD also nodes
        projected below the threshold whose normals keep within the shading
        bound (`deviation`, given when there is one) and, given `costs` (a
        function of positions in these arrays returning the cost columns),
        that cost no more to draw than their leaves.  clamp=False skips the
        near-plane clamp, exact for spheres known to lie beyond the near plane."""
        if not self.lod:
            return leaf
        small, depth = self._small(x, y, z, radius, size, clamp)
        if deviation is not None:
            np.logical_and(small, deviation <= self.normal_degrees, out=small)
        if costs is not None:
            at = np.flatnonzero(small if leaf is None else small & ~leaf)
            if at.size:
                small[at] = self._cheaper(at, costs(at), x, y, z, radius, depth)
        return small if leaf is None else np.logical_or(small, leaf, out=small)

    def _cheaper(self, at, columns, x, y, z, radius, nearest_depth) -> np.ndarray:
        """Whether nodes `at` cost no more than their leaves (cost.py): the
        node at its nearest depth, its leaves at its subtree bound's
        farthest, where they are cheapest; each leaf costs at least that at
        its own depth, so the cut never costs more than its leaves."""
        fixed, per_fragment, a, b, c, d, bound = columns
        if nearest_depth is None:  # orthographic: one scale everywhere
            own_scale = leaf_scale = self.pixel_scale
        else:
            own_scale = self.pixel_scale / nearest_depth[at]
            dx, dy, dz, dw = self.depth_row
            farthest = dx * x[at] + dy * y[at] + dz * z[at] + dw + self.sigma * bound
            leaf_scale = self.pixel_scale / np.maximum(farthest, self.near)
        return cost.own_cost(fixed, per_fragment, radius[at], own_scale) <= cost.leaves_cost(a, b, c, d, leaf_scale)

    def _small(self, x, y, z, radius, size, clamp: bool):
        """(projected below the threshold, nearest depth or None when orthographic)."""
        scaled = size * self.size_scale
        if self.near is None:  # orthographic: the size in pixels does not depend on depth
            return scaled < 1.0, None
        a, b, c, d = self.depth_row
        nearest_depth = a * x
        nearest_depth += b * y
        nearest_depth += c * z
        nearest_depth -= self.sigma * radius
        nearest_depth += d
        if clamp:
            np.maximum(nearest_depth, self.near, out=nearest_depth)
        return scaled < nearest_depth, nearest_depth


def _descend(flat: FlatHierarchy, table: _NodeColumns, view: ViewSpec, settings: LodSettings):
    if flat.node_count == 0:
        return np.zeros(0, dtype=np.int64), 0, 0, settings.mode
    mode = settings.mode
    if mode == "error" and not flat.has_errors:
        mode = "radius"  # no fit errors stored: use the support size
    frame = _Frame(view, settings, mode)
    lod, sigma = settings.enabled, frame.sigma
    size_cols = ("x", "y", "z", "radius", frame.size_name)
    if frame.near is None:  # orthographic needs no position for the size test
        size_cols = (frame.size_name,)
    bounded = frame.normal_degrees is not None
    if bounded:
        size_cols += ("deviation",)
    if frame.weigh_cost and "radius" not in size_cols:
        size_cols += ("radius",)

    def costs_of(ids):  # the cost columns of ids[at], gathered for the candidates only
        return (lambda at: table.get(table.COST_COLUMNS, ids[at])) if frame.weigh_cost else None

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
            x, y, z, radius, size, bound, leaf = table.get(
                ("x", "y", "z", "radius", frame.size_name, "bound", "leaf"), straddle)
            nearest = frame.nearest_plane(x, y, z)
            out = nearest < -sigma * bound
            culled += int(np.count_nonzero(out))
            deviation = table.get(("deviation",), straddle)[0] if bounded and lod else None
            stop = frame.stops(x, y, z, radius, size, leaf, deviation=deviation, costs=costs_of(straddle))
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
                names = size_cols + (("leaf",) if flat.mixed_levels[level] else ())
                cols = dict(zip(names, table.get(names, None if whole else inside, lo, hi)))
                # Bounds inside the frustum lie beyond the near plane: no clamp
                # (without culling, everything starts "inside": clamp).
                stop = frame.stops(cols.get("x"), cols.get("y"), cols.get("z"), cols.get("radius"),
                                   cols[frame.size_name], cols.get("leaf"), clamp=not settings.cull,
                                   deviation=cols.get("deviation"), costs=costs_of(inside))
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


def error_cut(model: SlimModel, max_error: float, normal_degrees: float | None = LOD_NORMAL_DEGREES,
              max_radius: float = math.inf) -> np.ndarray:
    """The coarsest cut, independent of any view, whose nodes' stored fit
    errors are at most `max_error` (model units), whose supports are at most
    `max_radius` across and whose normals stay within `normal_degrees` of
    their leaves' (shading.py; None: no bound): sorted original node ids.
    For work at a fixed scale (the render mesh's lattice), where leaves much
    finer than a cell only cost time."""
    flat = flatten_hierarchy(model)
    if flat.node_count == 0:
        return np.zeros(0, dtype=np.int64)
    if not flat.has_errors:  # no fit errors stored: nothing may stand in
        return np.sort(model.leaf_indices())
    ok = (flat.errors <= max_error) & (flat.radii <= max_radius)
    if normal_degrees is not None:
        ok &= normal_deviation(flat, model) <= normal_degrees
    drawn, level = [], np.arange(flat.level_start[0], flat.level_start[1], dtype=np.int64)
    while level.size:
        stop = (flat.child_count[level] == 0) | ok[level]
        drawn.append(level[stop])
        level = _children(flat, level[~stop], 0)
    return np.sort(flat.order[_join(drawn)])
