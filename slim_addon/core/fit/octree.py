"""The octree: implicit in the points' Morton order, every cell at every
level is a contiguous run of the sorted points.  Each cell with points gets
a node: centre = the centroid of its points, support radius = RADIUS_FACTOR
x the farthest of them (at least MIN_CELL_RADIUS x the cell), grown by
GROWTH until the sphere holds enough points.  Level by level the nodes are
fitted (local_fit) and chosen (selection); those that are no leaf split
into their children.  The node table grows one block per level."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .constants import GROWTH, MAX_GROWTH_STEPS, MIN_CELL_RADIUS, MORTON_DEPTH, RADIUS_FACTOR
from .local_fit import fit_nodes
from .options import FitOptions, Progress
from .preparation import FitData
from .selection import choose_degrees, fallback_planes, refit_small_supports
from .spatial import morton_codes


@dataclass
class NodeTable:
    """Growing node table in the normalized frame."""
    centers: list = field(default_factory=list)
    radii: list = field(default_factory=list)
    degrees: list = field(default_factory=list)
    coeffs: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    rms: list = field(default_factory=list)
    flips: list = field(default_factory=list)
    counts: list = field(default_factory=list)
    parents: list = field(default_factory=list)
    leaf: list = field(default_factory=list)
    cover: list = field(default_factory=list)  # uncovered radius (1 = fully fine)
    level: list = field(default_factory=list)
    first_point: list = field(default_factory=list)  # cell range in Morton order
    last_point: list = field(default_factory=list)
    count = 0

    def add(self, **cols) -> np.ndarray:
        n = len(cols["centers"])
        for key, val in cols.items():
            getattr(self, key).append(np.asarray(val))
        ids = np.arange(self.count, self.count + n)
        self.count += n
        return ids

    def flat(self) -> "NodeTable":
        """Each column as one array (lists of one)."""
        out = NodeTable()
        for key in self.__dataclass_fields__:
            setattr(out, key, [self.array(key)] if getattr(self, key) else [])
        out.coeffs = [np.concatenate(self.coeffs)] if self.coeffs else []
        out.centers = [np.concatenate(self.centers).reshape(-1, 3)] if self.centers else []
        out.count = self.count
        return out

    def array(self, key: str) -> np.ndarray:
        parts = getattr(self, key)
        return np.concatenate(parts) if parts else np.zeros(0)


class Octree:
    """The points sorted by Morton code (`order`); run() fits the tree level
    by level, down to max_level (cells about the tolerance unless the
    options fix it), into a NodeTable."""

    def __init__(self, data: FitData, options: FitOptions, report: Progress):
        self.data, self.options, self.report = data, options, report
        p = data.points
        self.lo = p.min(axis=0) - 1e-9
        self.size = float(np.max(p.max(axis=0) - self.lo)) * (1 + 1e-9) + 1e-12
        depth = MORTON_DEPTH
        if options.max_level is not None:
            self.max_level = int(options.max_level)
        else:
            # Stop once cells are about the tolerance.
            self.max_level = int(min(depth, max(1, math.ceil(math.log2(self.size / data.tol)) + 1)))
        ijk = np.floor((p - self.lo) / self.size * (1 << depth)).astype(np.int64)
        codes = morton_codes(np.clip(ijk, 0, (1 << depth) - 1))
        self.order = np.argsort(codes, kind="stable")
        self.codes = codes[self.order]
        self.depth = depth

    def run(self) -> NodeTable:
        data, opts = self.data, self.options
        nodes = NodeTable()
        n = len(data.points)
        # Active cells: ranges [start, end) of the sorted points and parent ids.
        start = np.array([0])
        end = np.array([n])
        parent = np.array([-1])
        settled = 0
        for level in range(self.max_level + 1):
            if start.size == 0:
                break
            last = level == self.max_level
            cell = self.size / (1 << level)
            c, r, offsets, members = self._supports(start, end, cell)
            fits = fit_nodes(data.points, data.normals, c, r, offsets, members, opts.max_degree,
                             opts.normal_weight, opts.curvature_weight)
            can_split = ((end - start) >= 2) & (not last)
            ch = choose_degrees(data, opts, c, r, fits, can_split, (offsets, members))
            # Leaves that never met the tolerance (too few points to split
            # further): try smaller supports around them, down to one point.
            stuck = np.flatnonzero(ch.leaf & ~ch.within)
            if stuck.size:
                refit_small_supports(data, opts, c, r, ch, stuck, start, end, self.order)
            degree, coeff, err, rms, flips, cover, leaf = (ch.degree, ch.coeff, ch.err, ch.rms, ch.flips,
                                                           ch.cover, ch.leaf)
            unusable = ~np.isfinite(err) | ~np.any(coeff[:, 1:] != 0, axis=1)
            if unusable.any():
                coeff[unusable], degree[unusable], err[unusable], rms[unusable] = fallback_planes(
                    data, c[unusable], r[unusable], offsets, members, np.flatnonzero(unusable))
            ids = nodes.add(centers=c, radii=r, degrees=degree, coeffs=coeff, errors=err, rms=rms, flips=flips,
                            counts=ch.counts, parents=parent, leaf=leaf, cover=np.where(leaf, cover, 1.0),
                            level=np.full(len(c), level), first_point=start, last_point=end)
            settled += int((end - start)[leaf].sum())
            self.report(0.08 + 0.77 * settled / n,
                        f"level {level}: {len(c)} nodes, {int(leaf.sum())} leaves, {settled}/{n} points settled")
            split = np.flatnonzero(~leaf)
            start, end, parent = self._children(start[split], end[split], ids[split], level + 1)
        return nodes

    def _supports(self, start, end, cell):
        """Centre, radius and the points inside the sphere of each cell."""
        data = self.data
        counts = end - start
        seg = np.repeat(np.arange(len(start)), counts)
        pos = np.repeat(start - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
        pts = data.points[self.order[pos]]
        c = np.zeros((len(start), 3))
        np.add.at(c, seg, pts)
        c /= counts[:, None]
        far = np.zeros(len(start))
        np.maximum.at(far, seg, np.linalg.norm(pts - c[seg], axis=1))
        r = np.maximum(RADIUS_FACTOR * far, MIN_CELL_RADIUS * cell)
        need = min(self.options.min_points, len(data.points))
        offsets, members = data.index.radius_query(c, r)
        for _ in range(MAX_GROWTH_STEPS):
            short = np.flatnonzero(np.diff(offsets) < need)
            if short.size == 0:
                break
            r[short] *= GROWTH
            offsets, members = _replace_rows(offsets, members, short, *data.index.radius_query(c[short], r[short]))
        return c, r, offsets, members

    def _children(self, start, end, ids, level):
        """Sub-ranges of the given cells at `level` (their children)."""
        if start.size == 0:
            return start, end, ids
        counts = end - start
        pos = np.repeat(start - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
        owner = np.repeat(np.arange(len(start)), counts)
        key = self.codes[pos] >> (3 * (self.depth - level))
        new = np.r_[True, (key[1:] != key[:-1]) | (owner[1:] != owner[:-1])]
        first = pos[new]
        last = np.r_[pos[np.flatnonzero(new)[1:] - 1] + 1, pos[-1] + 1]
        return first, last, ids[owner[new]]


def _replace_rows(offsets, members, rows, sub_offsets, sub_members):
    """CSR with the given rows' member lists replaced."""
    counts = np.diff(offsets).copy()
    counts[rows] = np.diff(sub_offsets)
    new_offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=new_offsets[1:])
    out = np.empty(int(new_offsets[-1]), dtype=np.int64)
    keep = np.ones(len(counts), dtype=bool)
    keep[rows] = False
    # Old rows that stay.
    kr = np.flatnonzero(keep)
    kc = counts[kr]
    src = np.repeat(offsets[kr] - (np.cumsum(kc) - kc), kc) + np.arange(int(kc.sum()))
    dst = np.repeat(new_offsets[kr] - (np.cumsum(kc) - kc), kc) + np.arange(int(kc.sum()))
    out[dst] = members[src]
    rc = counts[rows]
    dst = np.repeat(new_offsets[rows] - (np.cumsum(rc) - rc), rc) + np.arange(int(rc.sum()))
    out[dst] = sub_members
    return new_offsets, out
