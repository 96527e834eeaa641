"""Fit a SLIM model to a scan: hierarchical, sparse, low-degree, error-driven.

In the spirit of MPU (Ohtake et al. 2003) and SLIM (Ohtake et al. 2005), in
stages (one module each):

1. preparation: clean and normalize the scan (outliers, unit diagonal,
   normals, spacing, a cloud's curvature and noise).
2. octree: a node per occupied cell, level by level, with a support sphere
   that holds enough points.
3. local_fit: per node degrees 1, 2 and 3 by least squares on values,
   normals and normal curvature; error along each point's normal.
4. selection (with coverage): the lowest degree within tolerance whose zero
   set also stays on the data (zero-set samples checked against the scan,
   scan_distance) makes the node a leaf; otherwise it is subdivided and
   keeps its best fit as an internal node (LOD uses it).  A leaf that cannot
   split and still misses the tolerance is refitted on smaller supports,
   down to the tangent plane of a single point.
5. repair: leaves that still draw surface where there is no data are
   shrunk until they do not; points left uncovered get patch leaves;
   (closure) a mesh's faces between supports get leaves of their own.
6. assembly: the SlimModel in model units, with the fit's metadata.
7. colours (a scan with vertex colours only): a robust weighted mean of
   the scan's colours per node (colours.py).

Everything is batched: one Python loop per octree level and per bucket of
nodes of similar size; no per-point or per-node loops.
"""

from __future__ import annotations

import time
from dataclasses import asdict

from ..errors import SlimInputError
from ..formats.scan_io import Scan, scan_from_arrays
from ..model import SlimModel
from .assembly import assemble
from .closure import close_gaps, closes_gaps
from .colours import node_colours
from .octree import Octree
from .options import FitOptions, Progress, ProgressFn
from .preparation import prepare
from .repair import point_owner, repair_coverage


def fit_scan(scan: Scan, options: FitOptions | None = None, progress: ProgressFn | None = None) -> SlimModel:
    """Fit a model to a cleaned Scan (scan_io.load_scan / scan_from_arrays)."""
    options = (options or FitOptions()).check()
    report = Progress(progress)
    t0 = time.perf_counter()
    data = prepare(scan, options, report)
    tree = Octree(data, options, report)
    nodes = tree.run()
    if options.coverage:
        nodes = repair_coverage(data, nodes, options, report, tree.order)
        if closes_gaps(data, options):
            nodes = close_gaps(data, nodes, options, report, lambda table: point_owner(table, tree.order))
    model = assemble(data, nodes, options)
    if scan.colors is not None:
        report(0.99, "averaging the scan's colours per node")
        model.colors = node_colours(model, scan.points, scan.colors)
    model.metadata["fit"]["seconds"] = round(time.perf_counter() - t0, 3)
    report(1.0, f"fitted {model.node_count} nodes ({int(model.is_leaf.sum())} leaves)")
    return model


def fit_points(points, normals=None, faces=None, options: FitOptions | None = None,
               progress: ProgressFn | None = None, colors=None, **kw) -> SlimModel:
    """Fit raw arrays (colors: linear RGB per point, or None); keyword
    arguments override FitOptions fields."""
    try:
        if options is None:
            options = FitOptions(**kw)
        elif kw:
            options = FitOptions(**{**asdict(options), **kw})
    except TypeError as exc:
        raise SlimInputError(f"bad fit option: {exc}") from None
    return fit_scan(scan_from_arrays(points, normals, faces, colors), options, progress)
