"""Level of detail: frame time and image error against the threshold and
the shading bound (bench/report.py section "lod").

For a synthetic 327K-node torus and the bunny fit (the fit section's, or an
earlier run's in out/bench/models): GPU passes at 512x512 of the LOD cut
against all leaves, in three views: framed (the model fills the image), far
(it spans a quarter of it) and small (zoomed out until the all-leaves frame
covers 1/100 of the image, measured). Every threshold runs with the default
shading bound (defaults.LOD_NORMAL_DEGREES, core/lod/shading.py); some also
without it, so the table shows what the bound costs and what it keeps.
Frames with and without LOD alternate (the fastest of plan.lod_repeats each,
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
             "error projects to less than the threshold in pixels, with the shading bound its normals stay "
             f"within {LOD_NORMAL_DEGREES:g} degrees of its leaves', and drawing it costs no more than drawing its "
             "leaves (`core/lod/cost.py`)) against drawing every leaf, GPU passes in a "
             f"{SIZE}x{SIZE} frame, run on the model's screen rectangle as the 3D view runs them. Three views per model: framed (the model fills the image), far (it spans a quarter "
             f"of it) and small (it covers {SMALL_COVERAGE:.0%} of the image). Frames with and without LOD "
             f"alternate, the fastest of {plan.lod_repeats} each (interference on a shared machine only adds time), "
             "the cut's own time included. Image error against "
             "the all-leaves frame, over pixels both cover: depth difference along the ray in pixels (the pixel's "
             "footprint at that depth; 99th percentile and max); surface distance in pixels (the LOD hit's distance "
             "from the leaves' tangent plane at their hit, which the threshold bounds: along a grazing ray a "
             "distance d shows as a depth difference d / cos; \"facing\" pixels see the surface within "
             f"{math.degrees(math.acos(FACING_COS)):.1f} degrees of its normal); the silhouette shift (the farthest pixel that one "
             "frame covers and the other does not, or where they hit different sheets, from the all-leaves "
             "frame's nearest silhouette or sheet edge, in pixels); pixels whose normal turns by more than 2 "
             "degrees; and silhouette IoU.",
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
        leaves = model.leaf_indices()
        for view, zoom in _views(gpu, name, model, lod_bench):
            cam = lod_bench.leaf_framing(model, SIZE, zoom=zoom)
            pts, labels = [], []
            runs = [(t, LOD_NORMAL_DEGREES) for t in plan.lod_thresholds]
            runs += [(t, None) for t in UNBOUNDED_THRESHOLDS if plan.quick is False or t in plan.lod_thresholds]
            for threshold, bound in runs:
                cutter.clear_cache()
                cut = cutter.cut(cam, LodSettings(pixels=threshold, normal_degrees=bound))
                ms_all, ms_lod, full, lod = lod_bench.paired_frames(gpu.frame, name, model, cam, cut,
                                                                    plan.lod_repeats, best=True)
                err = lod_error(full, lod, cam, threshold)
                predicted = _model_cost(model, cam, leaves) / _model_cost(model, cam, cut.node_ids)
                rows.append({"model": name, "view": view, "threshold": threshold, "bound": bound,
                             "predicted": predicted,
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
                     "ms all leaves", "ms with LOD", "speed-up (cost model's)", "depth p99 / max px", "surface p99 / max px",
                     "silhouette shift px", "normals off > 2 deg", "IoU"],
                    [[r["model"], f"{r['view']} ({100 * r['coverage']:.1f}%)", f"{r['threshold']:g}",
                      "off" if r["bound"] is None else f"{r['bound']:g} deg", f"{r['drawn']:,} ({r['leaves']:,})",
                      fmt(r["cut_ms"]), fmt(r["ms_all"], ".0f"), fmt(r["ms_lod"], ".0f"),
                      f"{fmt(r['ms_all'] / r['ms_lod'])}x ({fmt(r['predicted'])}x)",
                      f"{fmt(r['depth_px_p99'], '.2f')} / {fmt(r['depth_px_max'], '.1f')}",
                      f"{fmt(r['surface_px_p99'], '.2f')} / {fmt(r['surface_px_max'], '.2f')}",
                      fmt(r["silhouette_px"], ".1f"), fmt(100 * r["normals_off"], ".2f") + "%", fmt(r["iou"], ".4f")] for r in rows]))
    page.plot("lod_error_vs_time", series, title="LOD with the shading bound: image error against frame time "
              "(labels: threshold)", caption=page.caption(gpu_device, "bench/section_lod.py"),
              xlabel="GPU ms per frame, cut included", ylabel="depth error p99, pixels", logx=True, logy=True)


def _model_cost(model, cam, ids) -> float:
    """cost.py's figure for drawing `ids` in this view (the cut's own model)."""
    from slim_addon.core.lod import cost
    from slim_addon.core.lod.cut import ViewSpec

    return cost.drawn_cost(model, ids, ViewSpec.from_camera(cam))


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
                     f"depth error along the ray p99 {r['depth_px_p99']:.2f} px (max {r['depth_px_max']:.1f} px), "
                     f"surface distance p99 {r['surface_px_p99']:.3f} px (max {r['surface_px_max']:.2f} px; "
                     f"{r['surface_over']:,} of {r['common_pixels']:,} pixels above the threshold, "
                     f"{r['surface_over_facing']:,} of them facing the view, max there "
                     f"{r['surface_px_max_facing']:.3f} px), "
                     f"silhouette shift {r['silhouette_px']:.1f} px, "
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
                 f"({slowest['ms_all'] / slowest['ms_lod']:.2f}x; the cost model's figure for it "
                 f"{slowest['predicted']:.2f}x, its least over all frames {min(r['predicted'] for r in rows):.2f}x; "
                 f"where a cut keeps nearly every leaf the two times differ by the machine's noise only).")
    return text


def _label(r: dict, where: bool = False) -> str:
    bound = "without the bound" if r["bound"] is None else "with the bound"
    return (f"{r['model']}, {r['view']}, " if where else "") + f"{r['threshold']:g} px {bound}"


FACING_COS = 0.3  # "facing" pixels: the view ray within 72.5 degrees of the normal


def lod_error(full: dict, lod: dict, cam, threshold: float) -> dict:
    """The LOD image against the all-leaves one (perspective cameras), over
    pixels both cover:
    - depth along the ray, in pixels (the pixel's footprint at that depth);
    - surface distance in pixels: the LOD hit's distance from the leaves'
      tangent plane at their hit, |(p_lod - p_all) . n_all|, what the
      threshold bounds (along a grazing ray a distance d becomes a depth
      difference d / cos: the depth column grows there, this one does not);
    - the silhouette shift: the largest distance, in pixels, from a pixel
      one image covers and the other does not, or where the two hit
      different sheets (surface distance above 1 px), to the all-leaves
      image's nearest silhouette or depth edge;
    - the share of normals off by > 2 degrees; IoU."""
    from slim_verify.stability import angle_deg

    both = full["mask"] & lod["mask"]
    union = full["mask"] | lod["mask"]
    have = bool(both.any())
    depth = full["depth"][both].astype(np.float64)
    per_depth = 2 * math.tan(math.radians(cam.fov_y_deg) / 2) / cam.height
    footprint = depth * per_depth  # model units per pixel
    px = np.abs(lod["depth"][both] - depth) / footprint
    offset = lod["position"][both].astype(np.float64) - full["position"][both]
    surface = np.abs(np.einsum("ij,ij->i", offset, full["normal"][both])) / footprint
    angle = angle_deg(full["normal"][both], lod["normal"][both])
    ray = full["position"][both].astype(np.float64) - np.asarray(cam.eye, dtype=np.float64)
    ray /= np.maximum(np.linalg.norm(ray, axis=1), 1e-300)[:, None]
    facing = np.abs(np.einsum("ij,ij->i", ray, full["normal"][both])) >= FACING_COS
    other_sheet = np.zeros_like(both)
    other_sheet[both] = surface > 1.0
    wrong = (full["mask"] ^ lod["mask"]) | other_sheet
    same_sheet = ~other_sheet[both]
    return {"depth_px_p99": float(np.percentile(px, 99)) if have else math.nan,
            "depth_px_max": float(px.max()) if have else math.nan,
            "surface_px_p99": float(np.percentile(surface, 99)) if have else math.nan,
            "surface_px_max": float(surface[same_sheet].max()) if same_sheet.any() else math.nan,
            "surface_px_max_facing": float(surface[same_sheet & facing].max()) if (same_sheet & facing).any()
            else math.nan,
            "surface_over": int(np.count_nonzero(surface[same_sheet] > threshold)),
            "surface_over_facing": int(np.count_nonzero(surface[same_sheet & facing] > threshold)),
            "common_pixels": int(both.sum()),
            "silhouette_px": _silhouette_shift(full, wrong, per_depth),
            "normals_off": float(np.mean(angle > 2.0)) if have else math.nan,
            "iou": float(both.sum() / max(union.sum(), 1))}


def _silhouette_shift(full: dict, wrong: np.ndarray, footprint_per_depth: float) -> float:
    """Largest distance (pixels) from a `wrong` pixel to the all-leaves
    image's edges: its silhouette, and the steps between neighbours on
    different sheets (one's hit more than a footprint off the other's
    tangent plane), from pixel centre to edge: the pixels either side of an
    edge are marked, and their centres lie 0.5 px from it. numpy only (the
    test environment has no scipy): 4-neighbour steps, and the nearest edge
    pixel through the fitter's own point index."""
    from slim_addon.core.fit.spatial import PointIndex

    if not wrong.any():
        return 0.0
    mask = full["mask"]
    edge = np.zeros_like(mask)
    position = full["position"].astype(np.float64)
    normal = full["normal"].astype(np.float64)
    footprint = np.where(mask, full["depth"], 1.0).astype(np.float64) * footprint_per_depth
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        gap = np.abs(np.einsum("...k,...k->...", position[b] - position[a], normal[a])) / footprint[a]
        step = (mask[a] != mask[b]) | (mask[a] & mask[b] & (gap > 1.0))  # silhouette or sheet step
        edge[a] |= step
        edge[b] |= step
    if not edge.any():
        return math.inf  # wrong pixels and no edge in the all-leaves frame to blame

    def pixels(m):
        rows, cols = np.nonzero(m)
        return np.column_stack([rows, cols, np.zeros(len(rows))]).astype(np.float64)
    distance, _ = PointIndex(pixels(edge)).nearest(pixels(wrong))
    return float(distance.max() + 0.5)


def _progress(text: str) -> None:
    from bench.report import _progress as progress

    progress(text)
