"""`fit SCAN -o MODEL.slim`: fit a SLIM surface to a scan (slim_addon/core/fit/).

    fit SCAN -o MODEL.slim|.slim2t [--tolerance T] [--relative] [--max-degree 1|2|3]
        [--reduce-cubics] [--workers N] [--cluster ADDRESS] [--tile-points N]
        [--report REPORT.json] [--views N] [--quiet]

Without --tolerance the tolerance is core/defaults.FIT_TOLERANCE (1e-3) of
the bounding-box diagonal; a
given --tolerance is in model units unless --relative makes it a fraction of
the diagonal.  A progress bar goes to stderr (--quiet: none).

A scan of more than --tile-points points (default core/fit/tiles.TILE_POINTS)
is fitted in tiles (docs/SCALING.md): on N worker processes (--workers,
default every core; 1: in this process) or on the Dask cluster whose
scheduler is at --cluster ADDRESS (the [cluster] extra).  Every way gives
the same nodes.

REPORT.json: input_points, nodes, leaves, max_level, seconds, tolerance,
diag, and rms / p99 / max: the distance from every input point to the
RENDERED surface (docs/RENDERING.md; core/metrics.surface_distances), with
"unmatched" points that have no surface within 32 tolerances; worst (the
farthest point: index, position, distance), worst_leaf (the leaf with the
largest fit error) and outliers (stray clusters found: how many, where,
dropped or kept); --views N also
renders the model from N of the 14 standard directions and reports how far
the drawn surface strays from the scan ("invented").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from ..core import defaults
from .arg_types import json_path, model_path, positive_float


def _views(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= 14:
        raise argparse.ArgumentTypeError(f"expected 0..14 views, got {value}")
    return value


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 1 or more workers, got {value}")
    return value


def _tile_points(text: str) -> int:
    value = _workers(text)
    if value < 1000:
        raise argparse.ArgumentTypeError(f"expected at least 1000 points per tile, got {value}")
    return value


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("fit", help="fit a SLIM surface to a scan (mesh or point cloud)",
                              description="Fit a hierarchical, sparse, low-degree implicit surface to a scan "
                                          "(PLY, OBJ, STL, OFF, GLB meshes; PLY, XYZ, PTS point clouds).")
    p.add_argument("scan", help="scan file")
    p.add_argument("-o", "--output", required=True, type=model_path, help="output model (.slim or .slim2t)")
    p.add_argument("--tolerance", type=positive_float, metavar="T",
                   help="largest fit error, model units (with --relative: fraction of the diagonal); "
                        f"default {defaults.FIT_TOLERANCE:g} of the diagonal")
    p.add_argument("--relative", action="store_true", help="read --tolerance as a fraction of the diagonal")
    p.add_argument("--reduce-cubics", action="store_true",
                   help="with a .slim2t output: replace cubic nodes by their best quadrics and print the largest "
                        "added error")
    p.add_argument("--max-degree", type=int, choices=(1, 2, 3), default=defaults.FIT_MAX_DEGREE,
                   help="highest polynomial degree")
    p.add_argument("--workers", type=_workers, metavar="N",
                   help="processes that fit a big scan's tiles (default: every core; 1: this process)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="fit the tiles on this Dask scheduler (tcp://HOST:8786; needs requirements-cluster.txt)")
    p.add_argument("--tile-points", type=_tile_points, metavar="N",
                   help="scans with more points are fitted in tiles of at most N points "
                        "(default: core/fit/tiles.TILE_POINTS)")
    p.add_argument("--report", type=json_path, metavar="REPORT.json", help="write the measurements here")
    p.add_argument("--views", type=_views, default=0, metavar="N",
                   help="also render N (<= 14) views and measure surface away from the scan (slower)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def fit_arguments(args) -> dict:
    """api.fit's tolerance, relative and max_degree from the command line."""
    from ..core.errors import SlimInputError

    if args.relative and args.tolerance is None:
        raise SlimInputError("--relative needs --tolerance (a fraction of the diagonal, e.g. 0.001)")
    if args.tolerance is None:
        return {"tolerance": defaults.FIT_TOLERANCE, "relative": True, "max_degree": args.max_degree}
    return {"tolerance": args.tolerance, "relative": args.relative, "max_degree": args.max_degree}


def run(args) -> int:
    from .. import api
    from ..core.errors import SlimInputError
    from ..core.fit import FitOptions
    from ..core.formats.scan_io import load_scan

    options = fit_arguments(args)
    FitOptions(**options).check()  # bad options fail before the scan is read
    if args.output.lower().endswith(".slim2t") and options["max_degree"] == 3 and not args.reduce_cubics:
        raise SlimInputError(".slim2t holds quadrics only: add --reduce-cubics or fit with --max-degree 2")
    t0 = time.perf_counter()
    scan = load_scan(args.scan)
    bar = None if args.quiet else ProgressBar(sys.stderr)
    try:
        runner = _cluster_runner(args, scan)
        try:
            model = api.fit(scan, progress=bar, workers=args.workers, tile_points=args.tile_points, runner=runner,
                            **options)
        finally:
            if runner is not None:
                runner.close()
    finally:
        if bar is not None:
            bar.close()
    fit_seconds = time.perf_counter() - t0
    model.metadata["source"] = args.scan
    if args.reduce_cubics:
        model, reduction = api.reduce_cubics(model)
        print(reduction.summary())
    for warning in api.save(model, args.output):
        print(f"warning: {warning}", file=sys.stderr)
    leaves = int(model.is_leaf.sum())
    fit = model.metadata["fit"]
    print(f"wrote {args.output}: {model.node_count} nodes, {leaves} leaves, {int(model.levels.max()) + 1} levels, "
          f"tolerance {fit['tolerance']:.4g}, {fit_seconds:.2f} s"
          + (", node colours from the scan's vertex colours" if model.colors is not None else ""))
    if args.report:
        report = build_report(model, scan, fit_seconds, args.views)
        d = report
        print(f"rendered surface vs scan: rms {d['rms']:.3g}, p99 {d['p99']:.3g}, max {d['max']:.3g} "
              f"({d['p99'] / d['tolerance']:.2f} / {d['max'] / d['tolerance']:.2f} tolerances), "
              f"{d['unmatched']} points unmatched")
        _write_json(args.report, report)
    return 0


def _cluster_runner(args, scan):
    """The Dask runner for --cluster when the scan is big enough for tiles."""
    if not args.cluster:
        return None
    from ..core.fit.tiles import TILE_POINTS

    if len(scan.points) <= (args.tile_points or TILE_POINTS):
        return None
    from .cluster import ClusterRunner  # the optional [cluster] extra

    return ClusterRunner(args.cluster)


def build_report(model, scan, fit_seconds: float, views: int = 0) -> dict:
    """The REPORT.json content (see the module docstring)."""
    import numpy as np

    from .. import api
    from ..core.fit import metrics

    fit = model.metadata["fit"]
    tol = float(fit["tolerance"])
    t0 = time.perf_counter()
    normals = scan.normals
    if normals is None:  # the metric needs a line per point; its sign does not matter
        from ..core.fit.normals import estimate_normals

        normals, _ = estimate_normals(scan.points)
    summary = api.fit_report(model, scan.points, normals)
    outside = api.fit_report(model, scan.points, normals, both_sides=False)
    report = {
        "scan": fit.get("source") or scan.source,
        "input_points": int(len(scan.points)),
        "nodes": model.node_count,
        "leaves": int(model.is_leaf.sum()),
        "max_level": int(model.levels.max()) if model.node_count else 0,
        "seconds": round(fit_seconds, 3),
        "tolerance": tol,
        "diag": float(fit["diag"]),
        "rms": _finite(summary["rms"]),
        "p99": _finite(summary["p99"]),
        "max": _finite(summary["max"]),
        "unmatched": summary["unmatched"],
        "mean": _finite(summary["mean"]),
        "worst": summary.get("worst"),
        "worst_leaf": fit.get("worst_leaf"),
        "outliers": fit.get("outliers"),
        "outside_only": {k: _finite(outside[k]) for k in ("rms", "p99", "max", "unmatched")},
        "degrees": {str(d): int(np.sum(model.degrees[model.is_leaf] == d)) for d in (1, 2, 3)},
        "oriented": bool(model.oriented),
        "normals": fit.get("normals"),
        "dropped": fit.get("dropped", {}),
        "leaves_over_tolerance": fit.get("leaves_over_tolerance"),
        **({"tiles": fit["tiles"]} if "tiles" in fit else {}),
        "measure": "distance along each point's normal line to the ray-based partition of unity the renderer "
                   "shows (nearer of the two sides); unmatched: no surface within 32 tolerances",
    }
    if views:
        inv = metrics.invented_surface(model, scan.points, scan.faces, directions=metrics.VIEW_DIRECTIONS[:views])
        s = metrics.summarize(inv)
        report["invented"] = {"views": views, "pixels": s["count"], "rms": _finite(s["rms"]),
                              "p99": _finite(s["p99"]), "max": _finite(s["max"]),
                              "beyond_3_tolerances": int(np.sum(~(inv <= 3 * tol))),
                              "to": "mesh triangles" if scan.is_mesh else "input points"}
    report["measure_seconds"] = round(time.perf_counter() - t0, 3)
    return report


def _finite(x):
    return float(x) if math.isfinite(x) else None


def _write_json(path: str, data: dict) -> None:
    from ..core.formats.model_io import atomic_write_bytes

    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode("utf-8"))


class ProgressBar:
    """`[#####.....]  45%  message` on one line of a terminal; on a pipe, a
    line per message, at most one every half second."""

    def __init__(self, stream, width: int = 30):
        self.stream, self.width = stream, width
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.last = 0.0
        self.shown = False

    def __call__(self, fraction: float, message: str) -> bool:
        now = time.perf_counter()
        if now - self.last < (0.1 if self.tty else 0.5) and fraction < 1.0:
            return True
        self.last = now
        filled = int(round(self.width * fraction))
        line = f"[{'#' * filled}{'.' * (self.width - filled)}] {100 * fraction:3.0f}%  {message}"
        if self.tty:
            self.stream.write("\r" + line[:118].ljust(118))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = True
        return True

    def close(self) -> None:
        if self.tty and self.shown:
            self.stream.write("\n")
            self.stream.flush()
