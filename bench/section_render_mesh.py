"""The lean render mesh against the uniform polygonizer (bench/report.py section "render_mesh").

For the bunny fit (the report's fit at the default tolerance, or one fitted
here with fit_scan and kept in out/bench/models/) and a synthetic rippled
torus of about 200K leaves, at several resolutions including the default
(defaults.RENDER_RESOLUTION): triangles, distance from the mesh to the SLIM
surface (max and 99th percentile over vertices, face centroids, edge
midpoints and face peaks, render_mesh.measure_error, in 1/1000 of the
diagonal) and generation time, for build_render_mesh (lean) and for today's
Convert to Mesh (polygonize alone, measured the same way); the scan's own
triangle count beside them.

    .venv/bin/python -m bench.report --quick --sections render_mesh --out /tmp/b2/benchmarks.md
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bench.svgplot import Series
from slim_addon.core.defaults import FIT_TOLERANCE, RENDER_RESOLUTION
from slim_verify.blender_runner import REPO

NEEDS_GPU = False
SCAN = REPO.parent / "shared" / "scans" / "bunny" / "bun_zipper.ply"
OWN_FIT = REPO / "out" / "bench" / "models" / "bunny_fit_render_mesh.slim"
SYNTHETIC = {"full": ((10, 5), 7), "quick": ((10, 5), 5)}  # 204,800 and 12,800 leaves
DIVISIONS = {"full": (48, 64, 96, 128, 192), "quick": (48, 128)}


def run(page, plan, fitted, gpu_device) -> None:
    from slim_addon.core.formats.model_io import load_model
    from slim_verify.synthetic import rippled_torus

    mode = "quick" if plan.quick else "full"
    default_div = round(1 / RENDER_RESOLUTION)
    divisions = sorted(set(DIVISIONS[mode]) | {default_div})
    page.add("## Render mesh: triangles against error and time", "",
             "`core/mesh/render_mesh.py`'s `build_render_mesh` (polygonize at the cell, error-bounded edge "
             "collapse to 0.1 cell, refinement of the edges still farther; docs/POLYGONIZE.md) against the "
             "uniform polygonizer alone (today's Convert to Mesh) at the same lattice cell (1/N of the "
             "diagonal). Errors: distance to the SLIM surface in 1/1000 of the diagonal, the max and 99th "
             "percentile over vertices, face centroids, edge midpoints and face peaks where a support covers "
             "the sample (`expected_error` is that max; *ext.*: the max on the polygonizer's extension across "
             "gaps between supports, at a scan's hole rims). Seconds: wall time of the whole generation, "
             "measurement included, on a shared machine.", "", f"Device: {page.cpu}. Measured {page.stamp}.", "")
    models = []
    bunny = _bunny(fitted, load_model, page)
    if bunny is not None:
        models.append(("bunny", bunny))
    roots, levels = SYNTHETIC[mode]
    models.append((f"torus {roots[0] * roots[1] * 4 ** (levels - 1) // 1000}K leaves", rippled_torus(roots, levels)))
    scan_faces = _scan_faces()
    rows, results = [], {"scan_faces": scan_faces, "models": {}}
    err_series, tri_series = [], []
    for name, model in models:
        lean, uniform = [], []
        for div in divisions:
            lean.append(_lean(model, 1 / div))
            uniform.append(_uniform(model, 1 / div))
        results["models"][name] = {"lean": lean, "uniform": uniform, "divisions": divisions}
        for div, ln, un in zip(divisions, lean, uniform):
            mark = " (default)" if div == default_div else ""
            for label, r in (("lean", ln), ("uniform", un)):
                rows.append([name, f"1/{div}{mark}", label, f"{r['faces']:,}", f"{r['max']:.3f}", f"{r['p99']:.3f}",
                             f"{r['ext']:.3f}", f"{r['seconds']:.1f}"])
        for label, data, style in (("lean", lean, "solid"), ("uniform", uniform, "dashed")):
            tag = f"{name}, {label}"
            err_series.append(Series(tag, [(r["seconds"], r["max"]) for r in data], line=style,
                                     labels=[f"{r['faces'] // 1000}K" for r in data]))
            tri_series.append(Series(tag, [(r["faces"], r["p99"]) for r in data], line=style,
                                     labels=[f"1/{d}" for d in divisions]))
    page.results["render_mesh"] = results
    page.add(*_table(["model", "cell", "mesh", "triangles", "max", "p99", "ext.", "seconds"], rows), "")
    if scan_faces:
        tri_series.append(Series(f"bunny scan mesh ({scan_faces:,} triangles) at the fit tolerance",
                                 [(scan_faces, FIT_TOLERANCE * 1000)], line="none", marker="square"))
    caption = page.caption(page.cpu, "bench/section_render_mesh.py")
    page.plot("render_mesh_error_vs_time", err_series, title="Render mesh: max error against generation time",
              caption=caption + "\nlabels: triangles", xlabel="seconds (wall, shared machine)",
              ylabel="max distance to the SLIM surface (1/1000 diag)")
    page.plot("render_mesh_error_vs_triangles", tri_series, title="Render mesh: p99 error against triangles",
              caption=caption + "\nlabels: lattice cell", xlabel="triangles",
              ylabel="p99 distance to the SLIM surface (1/1000 diag)")
    summary = _summary(results, default_div)
    if summary:
        page.add(summary, "")
        page.readme += [summary, ""]


def _bunny(fitted, load_model, page):
    """The report's bunny fit when it is at the default tolerance, else one
    fitted here at the default tolerance once and kept."""
    path = fitted.get("bunny") if fitted else None
    if path is not None and Path(path).exists():
        model = load_model(path)
        fit = model.metadata.get("fit", {})
        if fit.get("relative", True) and abs(float(fit.get("tolerance_option", -1.0)) - FIT_TOLERANCE) \
                < 1e-12:
            return model
    if OWN_FIT.exists():
        return load_model(OWN_FIT)
    if not SCAN.exists():
        page.add(f"*bunny: {SCAN} is missing here; skipped.*", "")
        return None
    from slim_addon.core.fit import fit_scan
    from slim_addon.core.formats.model_io import save_model
    from slim_addon.core.formats.scan_io import load_scan

    model = fit_scan(load_scan(SCAN))
    OWN_FIT.parent.mkdir(parents=True, exist_ok=True)
    save_model(model, OWN_FIT)
    return model


def _scan_faces() -> int:
    if not SCAN.exists():
        return 0
    import trimesh

    return int(len(trimesh.load(SCAN, process=False).faces))


def _diagonal(fld) -> float:
    lo, hi = fld.bounds()
    return float(np.linalg.norm(hi - lo))


def _lean(model, resolution: float) -> dict:
    from slim_addon.core.mesh.field import SlimField
    from slim_addon.core.mesh.render_mesh import build_render_mesh

    mesh = build_render_mesh(model, resolution)
    scale = 1000 / _diagonal(SlimField(model))
    s = mesh.stats
    return {"faces": int(len(mesh.faces)), "max": mesh.expected_error * scale, "p99": s["p99_error"] * scale,
            "ext": s["extension_max_error"] * scale, "seconds": mesh.seconds,
            "polygonize_seconds": s["polygonize_seconds"], "simplify_seconds": s.get("simplify_seconds", 0.0)}


def _uniform(model, resolution: float) -> dict:
    from slim_addon.core.mesh.field import SlimField
    from slim_addon.core.mesh.polygonize import polygonize
    from slim_addon.core.mesh.render_mesh import measure_error

    t0 = time.perf_counter()
    fld = SlimField(model)
    mesh = polygonize(fld, resolution, relative=True)
    dist, covered = measure_error(fld, mesh.vertices, mesh.faces, mesh.stats["extension_reach"])
    seconds = time.perf_counter() - t0
    scale = 1000 / _diagonal(fld)
    on, ext = dist[covered & np.isfinite(dist)], dist[~covered & np.isfinite(dist)]
    return {"faces": int(len(mesh.faces)), "max": float(on.max()) * scale,
            "p99": float(np.percentile(on, 99)) * scale, "ext": float(ext.max()) * scale if ext.size else 0.0,
            "seconds": seconds, "polygonize_seconds": mesh.stats["seconds"]}


def _table(head, rows):
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def _summary(results, default_div: int) -> str:
    data = results["models"].get("bunny")
    if not data or default_div not in data["divisions"]:
        return ""
    i = data["divisions"].index(default_div)
    ln, un = data["lean"][i], data["uniform"][i]
    scan = results["scan_faces"]
    return (f"**Render mesh** (bunny fit, default cell 1/{default_div} of the diagonal): {ln['faces']:,} triangles "
            f"(uniform polygonizer {un['faces']:,}; the scan {scan:,}), distance to the SLIM surface max "
            f"{ln['max']:.2f} / p99 {ln['p99']:.2f} (uniform {un['max']:.2f} / {un['p99']:.2f}) in 1/1000 of the "
            f"diagonal, generated in {ln['seconds']:.1f} s (uniform {un['seconds']:.1f} s; wall, shared machine).")
