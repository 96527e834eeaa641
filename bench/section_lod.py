"""Level of detail: frame time and image error against the threshold and
the shading bound (bench/report.py section "lod").

For a synthetic 327K-node torus and the bunny fit (the fit section's, or an
earlier run's in out/bench/models): GPU passes at 512x512 of the LOD cut
against all leaves, in three views: framed (the model fills the image), far
(it spans a quarter of it) and small (zoomed out until the all-leaves frame
covers 1/100 of the image, measured). Every threshold runs with the default
shading bound (defaults.LOD_NORMAL_DEGREES, core/lod/shading.py); some also
without it, so the table shows what the bound costs and what it keeps.
Frames with and without LOD alternate (median of plan.lod_repeats pairs,
the cut's own time included). Image error against the all-leaves frame over
pixels both cover: depth difference in pixels (p99, max), the share of
pixels whose normal turns by more than 2 degrees, silhouette IoU.

    .venv/bin/python -m bench.report --quick --sections lod --out /tmp/b/benchmarks.md
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

NEEDS_GPU = True
MODELS = {"torus-327k": ((12, 5), 7)}  # slim_verify.synthetic.rippled_torus arguments
UNBOUNDED_THRESHOLDS = (0.1, 1.0, 10.0)  # thresholds also run without the shading bound
SMALL_COVERAGE = 0.01  # the "small" view: the model covers this share of the image
SIZE = 512


def run(page, plan, fitted, gpu_device) -> None:
    from bench import lod as lod_bench
    from bench import machine, svgplot
    from bench.report import fmt, table
    from bench.svgplot import Series
    from slim_addon.core.defaults import LOD_NORMAL_DEGREES
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.lod.cut import LodCutter, LodSettings
    from slim_verify.synthetic import rippled_torus

    page.add("## Level of detail: frame time and image error against the threshold", "",
             "The LOD cut (`slim_addon/core/lod/`, error mode: a node stands in for its subtree when its stored fit "
             "error projects to less than the threshold in pixels and, with the shading bound, its normals stay "
             f"within {LOD_NORMAL_DEGREES:g} degrees of its leaves') against drawing every leaf, GPU passes at "
             f"{SIZE}x{SIZE}. Three views per model: framed (the model fills the image), far (it spans a quarter "
             f"of it) and small (it covers {SMALL_COVERAGE:.0%} of the image). Frames with and without LOD "
             f"alternate, median of {plan.lod_repeats} pairs, the cut's own time included. Image error against "
             "the all-leaves frame, over pixels both cover: depth difference in pixels (the pixel's footprint at "
             "that depth; 99th percentile), pixels whose normal turns by more than 2 degrees; and silhouette IoU.",
             "", f"Device: {gpu_device}. Measured {page.stamp}; {machine.load_text()}.", "")
    gpu = lod_bench.GpuFrames()
    cases = [(name, lambda name=name: rippled_torus(*MODELS[name])) for name in plan.lod_models]
    bunny = fitted.get("bunny")
    if bunny is not None and Path(bunny).exists():
        cases.append(("bunny fit", lambda p=bunny: load_model(p)))
    rows, series, prep = [], [], []
    for ci, (name, build) in enumerate(cases):
        model = build()
        cutter = LodCutter(model)
        first = cutter.cut(lod_bench.leaf_framing(model, SIZE), LodSettings(pixels=plan.lod_thresholds[0]))
        prep.append(f"{name} {model.node_count:,} nodes: {first.prepare_ms:.0f} ms")
        for view, zoom in _views(gpu, name, model, lod_bench):
            cam = lod_bench.leaf_framing(model, SIZE, zoom=zoom)
            pts, labels = [], []
            runs = [(t, LOD_NORMAL_DEGREES) for t in plan.lod_thresholds]
            runs += [(t, None) for t in UNBOUNDED_THRESHOLDS if plan.quick is False or t in plan.lod_thresholds]
            for threshold, bound in runs:
                cutter.clear_cache()
                cut = cutter.cut(cam, LodSettings(pixels=threshold, normal_degrees=bound))
                ms_all, ms_lod, full, lod = lod_bench.paired_frames(gpu.frame, name, model, cam, cut,
                                                                    plan.lod_repeats)
                err = lod_error(full, lod, cam)
                rows.append({"model": name, "view": view, "threshold": threshold, "bound": bound,
                             "coverage": float(full["mask"].mean()), "nodes": model.node_count,
                             "leaves": int(model.is_leaf.sum()), "drawn": cut.drawn, "cut_ms": cut.cut_ms,
                             "ms_all": ms_all, "ms_lod": ms_lod, **err})
                if bound is not None:
                    pts.append((ms_lod, max(err["depth_px_p99"], 1e-3)))
                    labels.append(f"{threshold:g}px")
                _progress(f"lod {name} {view} {threshold:g} px bound {bound}: {cut.drawn} drawn, {ms_lod:.0f} ms "
                          f"(all leaves {ms_all:.0f}), normals off {100 * err['normals_off']:.1f}%")
            color = svgplot.COLORS[ci % len(svgplot.COLORS)]
            series.append(Series(f"{name}, {view}", pts, color, {"framed": "solid", "far": "dashed"}.get(
                view, "dotted"), "circle", labels))
        gpu.release(name)
    page.results["lod"] = rows
    page.add(summary(rows), "", "One-off preparation per model, the first cut's `prepare_ms` (the breadth-first "
             "layout and the shading figures, kept by the cutter until the model changes; not in the frame times "
             "above): " + "; ".join(prep) + ".", "")
    page.readme += [f"**Level of detail** ({SIZE}x{SIZE}, {gpu_device}): " + summary(rows).replace("*", ""), ""]
    page.add(*table(["model", "view (coverage)", "threshold px", "shading bound", "nodes drawn (leaves)", "cut ms",
                     "ms all leaves", "ms with LOD", "speed-up", "depth p99 / max px", "normals off > 2 deg", "IoU"],
                    [[r["model"], f"{r['view']} ({100 * r['coverage']:.1f}%)", f"{r['threshold']:g}",
                      "off" if r["bound"] is None else f"{r['bound']:g} deg", f"{r['drawn']:,} ({r['leaves']:,})",
                      fmt(r["cut_ms"]), fmt(r["ms_all"], ".0f"), fmt(r["ms_lod"], ".0f"),
                      fmt(r["ms_all"] / r["ms_lod"]) + "x",
                      f"{fmt(r['depth_px_p99'], '.2f')} / {fmt(r['depth_px_max'], '.1f')}",
                      fmt(100 * r["normals_off"], ".2f") + "%", fmt(r["iou"], ".4f")] for r in rows]))
    page.plot("lod_error_vs_time", series, title="LOD with the shading bound: image error against frame time "
              "(labels: threshold)", caption=page.caption(gpu_device, "bench/section_lod.py"),
              xlabel="GPU ms per frame, cut included", ylabel="depth error p99, pixels", logx=True, logy=True)


def _views(gpu, name, model, lod_bench):
    """framed, far, and small: the zoom at which the all-leaves frame covers
    SMALL_COVERAGE of the image (coverage falls as 1/zoom^2; from far's)."""
    yield "framed", 1.0
    yield "far", 4.0
    cam = lod_bench.leaf_framing(model, SIZE, zoom=4.0)
    _, buffers = gpu.frame(name, model, cam, None)
    coverage = float(buffers["mask"].mean())
    yield "small", 4.0 * math.sqrt(max(coverage, 1e-6) / SMALL_COVERAGE)


def summary(rows: list[dict]) -> str:
    """The default per model and view, what the bound keeps, the small view
    against the 2x target, and the worst frames of the sweep."""
    from slim_addon.core.defaults import LOD_ERROR_PIXELS

    bounded = [r for r in rows if r["bound"] is not None]
    parts = []
    for r in (r for r in bounded if r["threshold"] == LOD_ERROR_PIXELS):
        parts.append(f"{r['model']}, {r['view']}: {r['drawn']:,} nodes for {r['leaves']:,} leaves, "
                     f"{r['ms_lod']:.0f} ms against {r['ms_all']:.0f} ms ({r['ms_all'] / r['ms_lod']:.2f}x), "
                     f"depth error p99 {r['depth_px_p99']:.2f} px (max {r['depth_px_max']:.1f} px), "
                     f"{100 * r['normals_off']:.1f}% of normals off by more than 2 degrees, IoU {r['iou']:.4f}")
    text = f"*At the defaults ({LOD_ERROR_PIXELS:g} px, shading bound on):* " + "; ".join(parts) + "." if parts else ""
    for model in dict.fromkeys(r["model"] for r in rows):
        small = [r for r in rows if r["model"] == model and r["view"] == "small"]
        if not small:
            continue
        keep = [r for r in small if r["normals_off"] <= 0.01]
        fastest_kept = max(keep, key=lambda r: r["ms_all"] / r["ms_lod"]) if keep else None
        fastest = max(small, key=lambda r: r["ms_all"] / r["ms_lod"])
        text += f" *{model} covering {100 * small[0]['coverage']:.1f}% of the image:* "
        if fastest_kept is not None:
            text += (f"the fastest cut with at most 1% of normals off by more than 2 degrees is "
                     f"{_label(fastest_kept)} at {fastest_kept['ms_all'] / fastest_kept['ms_lod']:.2f}x; ")
        text += (f"the fastest of the sweep is {_label(fastest)} at {fastest['ms_all'] / fastest['ms_lod']:.2f}x "
                 f"with {100 * fastest['normals_off']:.1f}% of normals off.")
    if bounded:
        worst = max(bounded, key=lambda r: r["normals_off"])
        slowest = max(bounded, key=lambda r: r["ms_lod"] / r["ms_all"])
        text += (f" Worst normals with the bound: {_label(worst, True)}: {100 * worst['normals_off']:.1f}% off by "
                 f"more than 2 degrees (depth p99 {worst['depth_px_p99']:.2f} px). Least gain: {_label(slowest, True)}: "
                 f"{slowest['ms_lod']:.0f} ms with LOD against {slowest['ms_all']:.0f} ms for all leaves "
                 f"({slowest['ms_all'] / slowest['ms_lod']:.2f}x).")
    return text


def _label(r: dict, where: bool = False) -> str:
    bound = "without the bound" if r["bound"] is None else "with the bound"
    return (f"{r['model']}, {r['view']}, " if where else "") + f"{r['threshold']:g} px {bound}"


def lod_error(full: dict, lod: dict, cam) -> dict:
    """The LOD image against the all-leaves one: depth p99 in pixels (the
    pixel's footprint at that depth), share of normals off by > 2 degrees, IoU."""
    from slim_verify.stability import angle_deg

    both = full["mask"] & lod["mask"]
    union = full["mask"] | lod["mask"]
    depth = full["depth"][both].astype(np.float64)
    footprint = depth * 2 * math.tan(math.radians(cam.fov_y_deg) / 2) / cam.height  # model units per pixel
    px = np.abs(lod["depth"][both] - depth) / footprint
    angle = angle_deg(full["normal"][both], lod["normal"][both])
    have = bool(both.any())
    return {"depth_px_p99": float(np.percentile(px, 99)) if have else math.nan,
            "depth_px_max": float(px.max()) if have else math.nan,
            "normals_off": float(np.mean(angle > 2.0)) if have else math.nan,
            "iou": float(both.sum() / max(union.sum(), 1))}


def _progress(text: str) -> None:
    from bench.report import _progress as progress

    progress(text)
