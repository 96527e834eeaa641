"""Error against run time: SLIM fits at several tolerances, Screened Poisson
at several depths, the same distance measures for both.

    .venv/bin/python bench/fit.py [--scans bunny/bun_zipper.ply armadillo.obj]
        [--tolerances 4e-3 2e-3 1e-3 5e-4] [--depths 6 7 8 9] [--views 14]
        [--million happy_buddha.obj] [--out out/bench_fit] [--svg docs/fit_error_vs_time.svg]

Scans are read from ../shared/scans (relative to the repo).  Every run is a
fresh child process, so "peak MB" is that process's peak resident memory
(Python + numpy baseline included) and nothing is cached between runs.
Seconds are wall time and CPU (process) time of the fit alone: the machine
may be shared, CPU time is the steadier figure.

Columns, distances in tolerances of 1e-3 x the bounding-box diagonal (the
default tolerance) so rows compare:
  scan->surface rms / p99 / max: every input point to the surface.  SLIM:
    the RENDERED surface (core/metrics.surface_distances, along the point's
    normal line, nearer side); Poisson: the closest point of its mesh (a
    shortest distance, so the comparison favours Poisson).
  invented max / >3: SLIM: every pixel of 14 rendered views to the scan
    (its triangles); Poisson: 300k area-uniform samples of its mesh to the
    scan; ">3" is the share farther than 3/1000 of the diagonal.  Large
    values are surface where the scan has none (filled holes).

Screened Poisson is Open3D's (a bench-only dependency, never bundled):
    .venv/bin/python -m pip install open3d-cpu    (needs libusb-1.0-0: apt-get install libusb-1.0-0)
Without it the Poisson rows are skipped with a note.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

SCANS = REPO.parent / "shared" / "scans"
UNIT = 1e-3  # distances are reported in units of UNIT x diagonal


# ------------------------------------------------------------ child jobs
def _peak_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def slim_job(path: str, tolerance: float, views: int, max_degree: int = 3, save: str | None = None) -> dict:
    from slim_addon.core.fit import metrics
    from slim_addon.core.fit import FitOptions, fit_scan
    from slim_addon.core.formats.scan_io import load_scan

    scan = load_scan(path)
    w0, c0 = time.perf_counter(), time.process_time()
    model = fit_scan(scan, FitOptions(tolerance=tolerance, max_degree=max_degree))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    peak = _peak_mb()
    if save:
        from slim_addon.core.formats.model_io import save_model

        save_model(model, save)
    diag = float(model.metadata["fit"]["diag"])
    unit = UNIT * diag
    d = metrics.summarize(metrics.surface_distances(model, scan.points, scan.normals, model.metadata["fit"]["tolerance"]))
    out = {"method": "SLIM", "setting": f"tol {tolerance:g}", "tolerance": tolerance, "wall": wall, "cpu": cpu,
           "peak_mb": peak, "nodes": model.node_count, "leaves": int(model.is_leaf.sum()),
           "quadric_leaves": int(np.sum(model.degrees[model.is_leaf] == 2)),
           "rms": d["rms"] / unit, "p99": d["p99"] / unit, "max": d["max"] / unit, "unmatched": d["unmatched"]}
    if views:
        inv = metrics.invented_surface(model, scan.points, scan.faces, resolution=256,
                                       directions=metrics.VIEW_DIRECTIONS[:views])
        out["inv_max"] = float(np.max(np.where(np.isfinite(inv), inv, 50 * unit))) / unit
        out["inv_beyond"] = float(np.mean(~(inv <= 3 * unit)))
    return out


def poisson_job(path: str, depth: int) -> dict:
    import open3d as o3d

    from slim_addon.core.formats.scan_io import load_scan
    from slim_addon.core.fit.triangle_index import TriangleIndex

    scan = load_scan(path)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan.points))
    pcd.normals = o3d.utility.Vector3dVector(scan.normals)
    w0, c0 = time.perf_counter(), time.process_time()
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    peak = _peak_mb()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    diag = float(np.linalg.norm(scan.points.max(0) - scan.points.min(0)))
    unit = UNIT * diag
    d = TriangleIndex(v, f).distance(scan.points, reach=50 * unit)
    from slim_addon.core.fit.metrics import summarize

    s = summarize(d)
    samples = _area_samples(v, f, 300_000)
    scan_tris = TriangleIndex(scan.points, scan.faces) if scan.is_mesh else None
    if scan_tris is not None:
        inv = scan_tris.distance(samples, reach=50 * unit)
    else:
        from slim_addon.core.fit.spatial import PointIndex

        inv = PointIndex(scan.points).nearest(samples, max_distance=50 * unit)[0]
    return {"method": "Poisson", "setting": f"depth {depth}", "depth": depth, "wall": wall, "cpu": cpu,
            "peak_mb": peak, "nodes": None, "leaves": None, "triangles": int(len(f)),
            "rms": s["rms"] / unit, "p99": s["p99"] / unit, "max": s["max"] / unit, "unmatched": s["unmatched"],
            "inv_max": float(np.max(np.where(np.isfinite(inv), inv, 50 * unit))) / unit,
            "inv_beyond": float(np.mean(~(inv <= 3 * unit)))}


def million_job(path: str, count: int) -> dict:
    """Fit `count` points sampled area-uniformly from a mesh (with normals)."""
    from slim_addon.core.fit import fit_scan
    from slim_addon.core.formats.scan_io import load_scan, scan_from_arrays

    src = load_scan(path)
    rng = np.random.default_rng(0)
    pts, tri = _area_samples(src.points, src.faces, count, rng, return_faces=True)
    f = src.faces[tri]
    nrm = np.cross(src.points[f[:, 1]] - src.points[f[:, 0]], src.points[f[:, 2]] - src.points[f[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm *= np.sign(np.einsum("ij,ij->i", nrm, src.normals[f[:, 0]]))[:, None]
    scan = scan_from_arrays(pts, nrm)
    del src
    w0, c0 = time.perf_counter(), time.process_time()
    model = fit_scan(scan)
    return {"method": "SLIM", "setting": f"{count} pts", "points": int(len(scan.points)),
            "wall": time.perf_counter() - w0, "cpu": time.process_time() - c0, "peak_mb": _peak_mb(),
            "nodes": model.node_count, "leaves": int(model.is_leaf.sum())}


def _area_samples(v, f, count, rng=None, return_faces=False):
    rng = rng or np.random.default_rng(1)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    tri = rng.choice(len(f), count, p=area / area.sum())
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    p = v[f[tri, 0]] + a[:, None] * (v[f[tri, 1]] - v[f[tri, 0]]) + b[:, None] * (v[f[tri, 2]] - v[f[tri, 0]])
    return (p, tri) if return_faces else p


def _in_child(fn, *args):
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(fn, args)


# ---------------------------------------------------------------- output
def table(rows: list[dict]) -> str:
    head = ("| method | setting | nodes | leaves | wall s | CPU s | peak MB | rms | p99 | max | unmatched "
            "| invented max | invented >3 |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        def f(key, fmt="{:.2f}"):
            val = r.get(key)
            return "-" if val is None else (fmt.format(val) if isinstance(val, float) and math.isfinite(val) else str(val))
        lines.append(f"| {r['method']} | {r['setting']} | {f('nodes')} | {f('leaves')} | {f('wall', '{:.1f}')} "
                     f"| {f('cpu', '{:.1f}')} | {f('peak_mb', '{:.0f}')} | {f('rms')} | {f('p99')} | {f('max')} "
                     f"| {f('unmatched')} | {f('inv_max')} | {f('inv_beyond', '{:.2%}')} |")
    return "\n".join(lines)


def error_series(series: dict[str, list[dict]]) -> list:
    """p99 (solid) and max (dashed) against CPU seconds, one colour per method and scan."""
    from bench.svgplot import COLORS, Series

    out = []
    for i, (name, rows) in enumerate(series.items()):
        rows = sorted(rows, key=lambda r: r["cpu"])
        labels = [r["setting"] for r in rows]
        for key, dashed, marker in (("p99", False, "circle"), ("max", True, "square")):
            out.append(Series(f"{name} {key}", [(r["cpu"], r.get(key)) for r in rows], COLORS[i % len(COLORS)],
                              "dashed" if dashed else "solid", marker, labels if key == "p99" else []))
    return out


def svg_plot(series: dict[str, list[dict]], path: Path, title: str, caption: str = "") -> None:
    """Log-log plot of p99 and max error (diag/1000) against CPU seconds."""
    from bench.svgplot import line_plot

    line_plot(path, error_series(series), title=title, caption=caption, xlabel="CPU seconds of the fit",
              ylabel="scan -> surface distance, 1/1000 of the diagonal")


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", nargs="+", default=["bunny/bun_zipper.ply", "armadillo.obj"])
    ap.add_argument("--tolerances", nargs="+", type=float, default=[4e-3, 2e-3, 1e-3, 5e-4])
    ap.add_argument("--depths", nargs="*", type=int, default=[6, 7, 8, 9])
    ap.add_argument("--views", type=int, default=14, help="views for the invented-surface check (0: skip)")
    ap.add_argument("--quadrics", action="store_true", help="also fit with max degree 2 (the paper's nodes)")
    ap.add_argument("--million", metavar="MESH", help="also fit 1M points sampled from this scan mesh")
    ap.add_argument("--out", default=str(REPO / "out" / "bench_fit"))
    ap.add_argument("--svg", default=None, help="plot file (default: OUT/error_vs_time.svg)")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        import open3d  # noqa: F401
        have_poisson = True
    except Exception as exc:  # ImportError, or a missing system library
        have_poisson = False
        print(f"Screened Poisson skipped: open3d does not import here ({exc}); "
              "install it with `.venv/bin/python -m pip install open3d-cpu`", file=sys.stderr)
    results, series = {}, {}
    for name in args.scans:
        path = SCANS / name
        if not path.exists():
            print(f"skip {name}: {path} not found", file=sys.stderr)
            continue
        rows = []
        for tol in args.tolerances:
            rows.append(_in_child(slim_job, str(path), tol, args.views))
            print(f"{name}: SLIM tol {tol:g}: {rows[-1]['cpu']:.1f} s CPU, {rows[-1]['nodes']} nodes", flush=True)
        if args.quadrics:
            for tol in args.tolerances:
                r = _in_child(slim_job, str(path), tol, 0, 2)
                r["method"] = "SLIM (quadrics)"
                rows.append(r)
        if have_poisson:
            for depth in args.depths:
                rows.append(_in_child(poisson_job, str(path), depth))
                print(f"{name}: Poisson depth {depth}: {rows[-1]['cpu']:.1f} s CPU", flush=True)
        results[name] = rows
        print(f"\n### {name}\n\n{table(rows)}\n", flush=True)
        short = Path(name).stem
        series[f"SLIM {short}"] = [r for r in rows if r["method"] == "SLIM"]
        if have_poisson:
            series[f"Poisson {short}"] = [r for r in rows if r["method"] == "Poisson"]
    if args.million:
        r = _in_child(million_job, str(SCANS / args.million), 1_000_000)
        results["million"] = [r]
        print(f"\n1M points from {args.million}: {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU, "
              f"peak {r['peak_mb']:.0f} MB, {r['nodes']} nodes ({r['leaves']} leaves)")
    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    svg = Path(args.svg) if args.svg else out_dir / "error_vs_time.svg"
    from bench import machine

    svg_plot(series, svg, "Error against run time: SLIM fits and Screened Poisson",
             f"{machine.cpu_text()}\n{machine.today()}; bench/fit.py")
    print(f"wrote {out_dir / 'results.json'} and {svg}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
