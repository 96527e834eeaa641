"""Node-level occlusion culling against a scene's depth buffer (pure numpy).

The viewport composites each SLIM frame into Blender's framebuffer with the
depth test LESS_EQUAL against the scene's window depth. A node whose every
contribution lies behind that depth at every pixel it can touch changes no
pixel of the composite, so it need not be drawn at all; an object whose
drawn nodes are all hidden costs no GPU pass.

Window depth is Blender's (docs/BACKENDS.md): NDC z in -1..1 stored as
0.5 z + 0.5, so 0 is the near plane and 1 the far plane (or nothing drawn);
both perspective and orthographic projections map view depth to it
monotonically.

`DepthPyramid` is a max-depth (Hi-Z) pyramid of the depth buffer (or of a
sub-rectangle of it), built once per frame with strided maxima per level
(and only when a test needs it): the texel at level L holds the largest
depth of its 2^L x 2^L pixels. `DepthPyramid.max_depth` bounds the largest
depth over each of many pixel rectangles from at most `TILES_PER_AXIS`^2
texels of the coarsest level whose tiles are small enough, vectorized over
the rectangles (a bound above the true maximum: never below it).

`model_nodes` (a `NodeSet`) and `visible` test nodes: a node's pixels lie
in the screen rectangle of its support sphere (core/render/screen_bounds.py,
exact, plus a pixel a side); the nearest depth anything of the node can
reach in the composite is its support's nearest depth less KAPPA radii
(pass 2 blends a node's hit into a pixel whose nearest hit p-hat is up to
KAPPA r nearer, and the blended position never lies nearer than p-hat:
docs/RENDERING.md). A node is culled only when that nearest depth, made
nearer still by the slacks below, is farther than a bound of the depth
over its rectangle: first the largest depth over the rectangle of all the
object's nodes (then no node rectangle is computed at all; nor when every
node is nearer than the smallest depth there), else the pyramid's bound
over its own. Then at a pixel the composite shows, the node is neither
p-hat (its hits are behind the scene there) nor blended into it (its hits
are more than KAPPA r behind p-hat); at a hidden pixel, removing it only
moves p-hat farther. So the composite is the same with the node culled.
Nodes reaching the near plane, rectangles not inside the pyramid and
depths that are not finite are never culled. Cost: O(nodes), vectorized.
"""

from __future__ import annotations

import math

import numpy as np

from .options import KAPPA
from .screen_bounds import clip_planes, sphere_screen_rects

# Texels read per rectangle and axis: a rectangle of extent e pixels is read
# at the coarsest level whose tiles (2^L pixels) still keep it within this
# many tiles a side, so its bound covers at most (1 + 1/(n-1)) e a side of
# extra pixels. 4 (16 gathers per node) keeps the bound tight at a cost of
# microseconds per thousand nodes.
TILES_PER_AXIS = 4
# Window depth the scene's surface may be nearer than the value read: the
# buffer is 24-bit or float32 (a step of 6e-8 near 1) and the composite's
# own gl_FragDepth is float32 arithmetic of a few ulps; 1e-6 is 16 such
# steps. A node kept too many costs a little time, one dropped wrongly a
# pixel.
WINDOW_DEPTH_SLACK = 1e-6
# Relative view depth by which a node's nearest depth is made nearer before
# the test: the GPU places hits in float32 relative to the model (1e-7 of
# its extent); 1e-4 of the depth covers that with room to spare.
VIEW_DEPTH_SLACK = 1e-4
# The 8 corners of a box: which coordinates come from its upper corner.
_CORNERS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=bool)
# Pixels added to every node rectangle on every side (the passes' quads
# carry a 0.01 px margin, gpu/frame.py; rounding of the bound itself).
RECT_MARGIN_PX = 1


def _depth_rows(projection: np.ndarray, perspective: bool) -> tuple[float, float]:
    """(P22, P23) of an OpenGL projection whose depth depends on z alone."""
    p = np.asarray(projection, dtype=np.float64)
    expected_w = (0.0, 0.0, -1.0, 0.0) if perspective else (0.0, 0.0, 0.0, 1.0)
    if p.shape != (4, 4) or p[2, 0] != 0.0 or p[2, 1] != 0.0 or tuple(p[3]) != expected_w:
        raise ValueError("occlusion needs an OpenGL projection whose depth depends on view z only")
    return float(p[2, 2]), float(p[2, 3])


def window_depth(view_depth, projection: np.ndarray, perspective: bool) -> np.ndarray:
    """Window depth (0 at near, 1 at far) of view-space depths (-z > 0)."""
    p22, p23 = _depth_rows(projection, perspective)
    d = np.asarray(view_depth, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc = (-p22 + p23 / d) if perspective else (-p22 * d + p23)
    return 0.5 * ndc + 0.5


def view_depth(window, projection: np.ndarray, perspective: bool) -> np.ndarray:
    """View-space depth of window depths (the inverse of window_depth)."""
    p22, p23 = _depth_rows(projection, perspective)
    ndc = 2.0 * np.asarray(window, dtype=np.float64) - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        return p23 / (ndc + p22) if perspective else (p23 - ndc) / p22


class DepthPyramid:
    """Max-depth pyramid of `depth` ((h, w) window depths, row 0 at the top)
    covering region pixels [x0, x0 + w) x [y0, y0 + h), origin = (x0, y0).
    `lo` and `hi` are the smallest and largest depth; the coarser levels
    are built on the first `max_depth` (a test that `lo` and `hi` decide
    needs none)."""

    def __init__(self, depth: np.ndarray, origin: tuple[int, int] = (0, 0)) -> None:
        level = np.asarray(depth, dtype=np.float32)
        if level.ndim != 2 or level.size == 0:
            raise ValueError(f"depth must be a non-empty 2D array, got shape {level.shape}")
        self.origin = (int(origin[0]), int(origin[1]))
        self.height, self.width = level.shape
        shapes = [level.shape]
        while shapes[-1] != (1, 1):
            h, w = shapes[-1]
            shapes.append((-(-h // 2), -(-w // 2)))
        sizes = np.array([h * w for h, w in shapes], dtype=np.int64)
        self._shapes = shapes
        self._widths = np.array([w for _, w in shapes], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._flat = np.empty(int(sizes.sum()), dtype=np.float32)
        base = self._level(0)
        base[...] = level
        self.lo, self.hi = float(base.min()), float(base.max())  # NaN if any is NaN
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)):
            # Anything but a finite depth could hide nothing: it counts as the far end.
            base[~np.isfinite(base)] = np.inf
            self.lo, self.hi = float(base.min()), float(base.max())
        self._built = len(shapes) == 1

    def _level(self, k: int) -> np.ndarray:
        h, w = self._shapes[k]
        return self._flat[self._offsets[k]:self._offsets[k] + h * w].reshape(h, w)

    @property
    def levels(self) -> list[np.ndarray]:
        self._build()
        return [self._level(k) for k in range(len(self._shapes))]

    def _build(self) -> None:
        """Each level from the one below: maxima of row pairs, then of column
        pairs, written in place (an odd last row or column is its own pair)."""
        if self._built:
            return
        for k in range(1, len(self._shapes)):
            a, out = self._level(k - 1), self._level(k)
            h, w = a.shape
            rows = np.empty((out.shape[0], w), dtype=np.float32)
            np.maximum(a[0:h - 1:2], a[1::2], out=rows[:h // 2])
            if h % 2:
                rows[-1] = a[-1]
            np.maximum(rows[:, 0:w - 1:2], rows[:, 1::2], out=out[:, :w // 2])
            if w % 2:
                out[:, -1] = rows[:, -1]
        self._built = True

    def extremes(self, x0: int, y0: int, x1: int, y1: int) -> tuple[float, float]:
        """(smallest, largest) depth over one region rectangle; (-inf, inf)
        when it is empty or not entirely inside the pyramid."""
        ox, oy = self.origin
        x0, y0, x1, y1 = x0 - ox, y0 - oy, x1 - ox, y1 - oy
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            return -np.inf, np.inf
        if (x0, y0, x1, y1) == (0, 0, self.width, self.height):
            return self.lo, self.hi
        part = self._level(0)[y0:y1, x0:x1]
        return float(part.min()), float(part.max())

    def max_depth(self, x0, y0, x1, y1) -> np.ndarray:
        """An upper bound (float64) of the largest depth over each region
        rectangle [x0, x1) x [y0, y1) (row 0 at the top); +inf for empty
        rectangles and those not entirely inside the pyramid."""
        self._build()
        ox, oy = self.origin
        x0 = np.asarray(x0, dtype=np.int64) - ox
        x1 = np.asarray(x1, dtype=np.int64) - ox
        y0 = np.asarray(y0, dtype=np.int64) - oy
        y1 = np.asarray(y1, dtype=np.int64) - oy
        inside = (x0 >= 0) & (y0 >= 0) & (x1 <= self.width) & (y1 <= self.height) & (x1 > x0) & (y1 > y0)
        x0, y0 = np.where(inside, x0, 0), np.where(inside, y0, 0)
        x1, y1 = np.where(inside, x1, 1), np.where(inside, y1, 1)
        extent = np.maximum(x1 - x0, y1 - y0)
        top = len(self.levels) - 1
        level = np.ceil(np.log2(np.maximum(extent / (TILES_PER_AXIS - 1), 1.0))).astype(np.int64)
        level = np.clip(level, 0, top)
        for _ in range(2):  # rounding of log2: step up where a rectangle still spans too many tiles
            span = np.maximum(((x1 - 1) >> level) - (x0 >> level), ((y1 - 1) >> level) - (y0 >> level))
            level = np.where((span >= TILES_PER_AXIS) & (level < top), level + 1, level)
        tx0, ty0 = x0 >> level, y0 >> level
        tx1, ty1 = (x1 - 1) >> level, (y1 - 1) >> level
        base, row = self._offsets[level], self._widths[level]
        # Tiles past a rectangle's last one repeat the last (read twice, no harm).
        rows = [base + np.minimum(ty0 + dy, ty1) * row for dy in range(TILES_PER_AXIS)]
        cols = [np.minimum(tx0 + dx, tx1) for dx in range(TILES_PER_AXIS)]
        bound = self._flat[rows[0] + cols[0]]
        for r in rows:
            for c in cols:
                np.maximum(bound, self._flat[r + c], out=bound)
        return np.where(inside, bound.astype(np.float64), np.inf)


class NodeSet:
    """Nodes to test, in view space. centers_view: (N, 3); radii_view: (N,)
    radii of view spheres holding each node's support (screen rectangles);
    reach_view: (N,) how far nearer than the centre anything of the node
    can reach in the composite (the support's depth extent times 1 +
    KAPPA); projection: the OpenGL projection the depth buffer was drawn
    with; width, height: the region's pixels; clip: (near, far) if known.

    `window`: each node's nearest window depth in the composite, less the
    slacks; `keep`: never culled (it reaches the near plane); `rect`: a
    region rectangle (x0, y0, x1, y1, row 0 at the top) holding every
    other node's pixels (the projected box of their spheres, plus margins;
    the whole region when that box reaches the eye plane), None when no
    node is left to test. The nodes' own rectangles (`rects()`) are
    computed only when a test needs them."""

    def __init__(self, centers_view, radii_view, reach_view, projection, width: int, height: int,
                 perspective: bool, clip: tuple[float, float] | None = None) -> None:
        # (3, N) rows, contiguous: every per-axis step below reads one row.
        self._rows = np.ascontiguousarray(np.asarray(centers_view, dtype=np.float64).reshape(-1, 3).T)
        self.centers = self._rows.T  # (N, 3), a view
        self.radii = np.asarray(radii_view, dtype=np.float64).reshape(-1)
        reach = np.asarray(reach_view, dtype=np.float64).reshape(-1)
        self.projection = np.asarray(projection, dtype=np.float64)
        self.width, self.height, self.perspective = int(width), int(height), bool(perspective)
        self.clip = clip_planes(self.projection, perspective) if clip is None else (float(clip[0]), float(clip[1]))
        near = self.clip[0]
        nearest = (-self._rows[2] - reach) * (1.0 - VIEW_DEPTH_SLACK)
        self.keep = ~(nearest > near)  # ~(>): NaN too
        self.window = (window_depth(np.where(self.keep, 1.0 + near, nearest), self.projection, perspective)
                       - WINDOW_DEPTH_SLACK)
        self.rect = self._box_rect(~self.keep)
        self._rects = None

    def _box_rect(self, test: np.ndarray) -> tuple[int, int, int, int] | None:
        if not test.any():
            return None
        rows, r = (self._rows, self.radii) if test.all() else (self._rows[:, test], self.radii[test])
        corners = np.where(_CORNERS, (rows + r).max(axis=1), (rows - r).min(axis=1))  # (8, 3) of the spheres' box
        w, h = self.width, self.height
        clip = corners @ self.projection[:, :3].T + self.projection[:, 3]
        if not (clip[:, 3].min() > 0.0):  # the box reaches the eye plane: its projection is unbounded
            return 0, 0, w, h
        ndc = clip[:, :2] / clip[:, 3:4]
        (nx0, ny0), (nx1, ny1) = ndc.min(axis=0).tolist(), ndc.max(axis=0).tolist()
        if not all(math.isfinite(v) for v in (nx0, ny0, nx1, ny1)):
            return 0, 0, w, h
        m = RECT_MARGIN_PX + 1  # the nodes' own margin and one for rounding
        x0 = max(math.floor((nx0 + 1.0) * 0.5 * w) - m, 0)
        x1 = min(math.ceil((nx1 + 1.0) * 0.5 * w) + m, w)
        y0 = max(math.floor((1.0 - ny1) * 0.5 * h) - m, 0)
        y1 = min(math.ceil((1.0 - ny0) * 0.5 * h) + m, h)
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def rects(self):
        """Each node's pixel rectangle (margin added, clipped to the region)
        as (x0, y0, x1, y1, offscreen) arrays, computed once."""
        if self._rects is None:
            r = sphere_screen_rects(self.centers, self.radii, self.projection, self.width, self.height,
                                    self.perspective, self.clip)
            m = RECT_MARGIN_PX
            self._rects = (np.maximum(r.x0 - m, 0), np.maximum(r.y0 - m, 0), np.minimum(r.x1 + m, self.width),
                           np.minimum(r.y1 + m, self.height), r.offscreen)
        return self._rects


def model_nodes(centers: np.ndarray, radii: np.ndarray, model_view: np.ndarray, projection: np.ndarray,
                width: int, height: int, perspective: bool, clip: tuple[float, float] | None = None) -> NodeSet:
    """The NodeSet of nodes given in model space (centres, support radii)
    under `model_view` (which may scale, also non-uniformly): view spheres
    of radius sigma r (sigma its largest singular value) hold the supports,
    and a support's depth extent is r times the length of the view depth
    row."""
    mv = np.asarray(model_view, dtype=np.float64)
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    m = mv[:3, :3]
    rows = m @ c.T + mv[:3, 3:4]  # (3, N): NodeSet keeps rows
    gram = m.T @ m
    scale2 = float(np.trace(gram)) / 3.0
    if np.abs(gram - scale2 * np.eye(3)).max() <= 1e-12 * scale2:
        sigma = math.sqrt(scale2)  # rotation times uniform scale (views, most objects)
    else:
        sigma = float(np.linalg.norm(m, 2))
    depth_extent = math.sqrt(float(mv[2, :3] @ mv[2, :3]))
    return NodeSet(rows.T, sigma * r, (1.0 + KAPPA) * depth_extent * r, projection, width, height,
                   perspective, clip)


def visible(pyramid: DepthPyramid, nodes: NodeSet) -> np.ndarray:
    """(N,) bool: the nodes that may change a pixel of the composite (see
    the module docstring). The depth's extremes over `nodes.rect` decide
    first: nodes nearer than its nearest depth all stay, nodes behind its
    farthest all go (their pixels lie inside it); only otherwise are the
    nodes' own rectangles bounded with the pyramid. Off-screen nodes stay
    on that path (the frustum cull's business)."""
    out = np.ones(nodes.keep.shape, dtype=bool)
    test = np.flatnonzero(~nodes.keep)
    if not test.size or nodes.rect is None:
        return out
    window = nodes.window[test]
    lo, hi = pyramid.extremes(*nodes.rect)
    if not window.max() > lo:
        return out
    if window.min() > hi:
        out[test] = False
        return out
    x0, y0, x1, y1, offscreen = nodes.rects()
    test = test[~offscreen[test]]
    bound = pyramid.max_depth(x0[test], y0[test], x1[test], y1[test])
    out[test] = ~(nodes.window[test] > bound)
    return out


def visible_model_nodes(pyramid: DepthPyramid, centers: np.ndarray, radii: np.ndarray, model_view: np.ndarray,
                        projection: np.ndarray, width: int, height: int, perspective: bool,
                        clip: tuple[float, float] | None = None) -> np.ndarray:
    """visible() of model_nodes(): the nodes of a model that may show."""
    return visible(pyramid, model_nodes(centers, radii, model_view, projection, width, height, perspective, clip))
