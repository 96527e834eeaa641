"""LOD and view-frustum culling benchmark, next to the paper's Table 1.

    .venv/bin/python -m bench.lod                  # synthetic tori up to 1.3 M nodes
    .venv/bin/python -m bench.lod --sizes 1m --backend cpu
    .venv/bin/python -m bench.lod MODEL.slim ...   # your own models too
    make bench-lod                                 # all of them, rewriting docs/LOD.md's figures
    .venv/bin/python -m bench.lod --degree-cost    # re-measure cut.py's cost-model constants
    .venv/bin/python -m bench.lod --sizes 327k --backend gpu --repeat 3 --views 4   # a quick check

For every model, a full 512x512 view framed on its leaves:
- cut time (median and max over an orbit of 24 views, cache cleared every
  frame, i.e. what a moving camera pays), nodes visited and drawn;
- frame time with all leaves and with the LOD cut (cut included), with the
  GPU passes (Blender's gpu module; here Mesa llvmpipe on the CPU cores)
  and/or the float64 CPU reference ray caster, and how close the two
  pictures are (share of pixels with normals off by more than 2 degrees,
  depth difference p99 in pixels, silhouette IoU), and the gain predicted by
  the cut's cost model; each framed and from --zooms times as far (10: the
  model covers 1/100 of the region).  The bunny fit of `make bench` is
  included when present.

Models "24k", "82k", "327k", "1m" are synthetic rippled tori
(slim_verify/synthetic.py): quadtree hierarchies of osculating paraboloids with
sampled per-node errors.  Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from slim_addon.core.render.camera import Camera
from slim_addon.core.lod.cut import LodCutter, LodSettings
from slim_verify.synthetic import rippled_torus

DOC = Path(__file__).resolve().parents[1] / "docs" / "LOD.md"
DOC_BLOCK = "make bench-lod (bench/lod.py)"
# The bunny fit that `make bench` writes (bench/report.py); included when present.
BUNNY = Path(__file__).resolve().parents[1] / "out" / "bench" / "models" / "bunny_fit.slim"
SYNTHETIC = {  # name: (root grid, levels)
    "24k": ((6, 3), 6),
    "82k": ((12, 5), 6),
    "327k": ((12, 5), 7),
    "1m": ((12, 5), 8),
}
# Kanai et al. 2006, Table 1 (512x512, GeForce 7900 GTX): fps -> ms.
PAPER = [
    ("lucy (paper)", 915151, 691978, 1e3 / 3.50, 1e3 / 6.45, 130696),
    ("david (paper)", 1221100, 932720, 1e3 / 2.63, 1e3 / 7.08, 126466),
]


def leaf_framing(model, size: int, direction=(0.35, 0.25, 1.0), zoom: float = 1.0) -> Camera:
    """The leaves' bounding sphere framed, from `zoom` times as far (the
    model then spans 1/zoom of the image)."""
    leaf = model.is_leaf
    lo, hi = model.bounds(leaves_only=True)
    center = 0.5 * (lo + hi)
    radius = float((np.linalg.norm(model.centers[leaf] - center, axis=1) + model.radii[leaf]).max())
    return Camera.framing(center, zoom * radius, size, size, direction=direction)


def orbit(model, size: int, count: int):
    for k in range(count):
        a = 2 * math.pi * k / count
        yield leaf_framing(model, size, direction=(math.cos(a), 0.35 + 0.3 * math.sin(3 * a), math.sin(a)))


def time_cuts(cutter: LodCutter, cams, settings: LodSettings):
    """Wall ms (the cut's own cut_ms), CPU ms (process time) and the results."""
    times, cpu, results = [], [], []
    for cam in cams:
        cutter.clear_cache()
        c0 = time.process_time()
        res = cutter.cut(cam, settings)
        cpu.append((time.process_time() - c0) * 1e3)
        times.append(res.cut_ms)
        results.append(res)
    return times, cpu, results


def compare(a: dict, b: dict, cam: Camera | None = None) -> tuple[float, ...]:
    """(fraction of common pixels with normals within 2 degrees, silhouette
    IoU, depth difference p99 in pixels: over the pixel's footprint at that
    depth, NaN without a perspective camera)."""
    both = a["mask"] & b["mask"]
    union = a["mask"] | b["mask"]
    cos = np.sum(a["normal"][both].astype(float) * b["normal"][both], axis=1)
    ok = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= 2.0
    depth_px = float("nan")
    if cam is not None and cam.is_perspective and both.any():
        depth = a["depth"][both].astype(np.float64)
        footprint = depth * 2 * math.tan(math.radians(cam.fov_y_deg) / 2) / cam.height
        depth_px = float(np.percentile(np.abs(b["depth"][both] - depth) / footprint, 99))
    return (float(ok.mean()) if both.any() else float("nan"), float(both.sum() / max(union.sum(), 1)), depth_px)


class GpuFrames:
    def __init__(self) -> None:
        import bpy  # noqa: F401  (background mode)

        from slim_addon.blender.gpu_context import ensure_gpu_context
        from slim_addon.blender.gpu_renderer import SlimGpuRenderer

        ensure_gpu_context()
        self.renderer = SlimGpuRenderer()
        import gpu

        self.device = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"

    def frame(self, name, model, cam, node_ids):
        gm = self.renderer.model(name, 0, model)  # uploaded once per model
        args = (gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height)
        ms = self.renderer.render(*args, node_ids=node_ids, timing=True)["ms_total"]
        return ms, self.renderer.read_buffers()

    def release(self, name) -> None:
        self.renderer.release(name)


def cpu_frame(name, model, cam, node_ids):
    from slim_addon.core.render.raycast import render_with_stats

    buffers, stats = render_with_stats(model, cam, node_ids=node_ids)
    return stats["ms_total"], buffers


def paired_frames(frame, name, model, cam, cut, repeat: int):
    """Alternate all-leaves and LOD frames (the machine is shared: load
    swings hit both alike): median ms of each, LOD including its cut time,
    and the last all-leaves and LOD buffers."""
    frame(name, model, cam, None)  # warm-up: shaders, textures
    frame(name, model, cam, cut.node_ids)
    all_ms, lod_ms = [], []
    for _ in range(repeat):
        ms, img_all = frame(name, model, cam, None)
        all_ms.append(ms)
        ms, img_lod = frame(name, model, cam, cut.node_ids)
        lod_ms.append(ms + cut.cut_ms)
    return statistics.median(all_ms), statistics.median(lod_ms), img_all, img_lod


def paired_summary(frame, name, model, cam, cut, repeat: int):
    """(ms all leaves, ms LOD, normals within 2 degrees, IoU, depth p99 px)."""
    ms_all, ms_lod, img_all, img_lod = paired_frames(frame, name, model, cam, cut, repeat)
    return (ms_all, ms_lod) + compare(img_all, img_lod, cam)


def model_cost_ratio(model, cam, cut) -> float:
    """All leaves' cost over the cut's, by cut.py's cost model."""
    from slim_addon.core.lod.cut import ViewSpec, node_costs

    view = ViewSpec.from_camera(cam)
    leaf = model.is_leaf
    ids = cut.node_ids
    return float(node_costs(view, model.centers[leaf], model.radii[leaf], model.degrees[leaf]).sum()
                 / max(node_costs(view, model.centers[ids], model.radii[ids], model.degrees[ids]).sum(), 1e-300))


def flat_sheet(degree: int, n: int, support: float) -> "SlimModel":
    """n x n flat nodes of one degree on the square [-1, 1]^2 (z = 0), radius
    `support` x the spacing; degree 2 and 3 nodes carry small bending terms so
    that the shader evaluates their full polynomial."""
    from slim_addon.core.model import SlimModel

    h = 2.0 / n
    g = (np.arange(n) + 0.5) * h - 1.0
    x, y = np.meshgrid(g, g, indexing="ij")
    centers = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    coeffs = np.zeros((n * n, 20))
    coeffs[:, 3] = 1.0  # u_z
    if degree >= 2:
        coeffs[:, 4] = 1e-3  # u_x^2
    if degree >= 3:
        coeffs[:, 10] = 1e-3  # u_x^3
    return SlimModel(centers, np.full(n * n, support * h), np.full(n * n, degree), coeffs)


def degree_cost(gpu: "GpuFrames", size: int, repeat: int) -> dict:
    """Fragment cost per quad pixel of degree 2 and 3 relative to degree 1,
    and the per-node (instance) cost in degree-1 quad pixels, from flat
    sheets whose quads cover the same screen area (cut.py owns the ratios).
    t = base + nodes * c0 + area * f(degree); the support factor changes the
    area at a fixed node count, the node count changes c0 at a fixed area."""
    from slim_addon.core.lod.cut import ViewSpec, quad_pixels

    def run(degree, n, support):
        model = flat_sheet(degree, n, support)
        cam = Camera.framing((0.0, 0.0, 0.0), 1.05 * math.sqrt(2.0), size, size, direction=(0.0, 0.0, 1.0))
        name = f"sheet-{degree}-{n}-{support}"
        gpu.frame(name, model, cam, None)
        ms = statistics.median(gpu.frame(name, model, cam, None)[0] for _ in range(repeat))
        gpu.release(name)
        view = ViewSpec.from_camera(cam)
        return ms, float(quad_pixels(view, model.centers, model.radii).sum())

    t = {key: run(*key) for key in ((1, 32, 1.5), (1, 32, 0.75), (2, 32, 1.5), (3, 32, 1.5), (1, 64, 1.5))}
    (t1, a1), (t1s, a1s) = t[(1, 32, 1.5)], t[(1, 32, 0.75)]
    f1 = (t1 - t1s) / (a1 - a1s)  # ms per degree-1 quad pixel
    out = {"ms": {f"degree {d}, {n}x{n}, support {s}": v[0] for (d, n, s), v in t.items()},
           "ms_per_megapixel_degree1": f1 * 1e6}
    for d in (2, 3):
        out[f"degree {d} / degree 1"] = 1.0 + (t[(d, 32, 1.5)][0] - t1) / (f1 * a1)
    t64, a64 = t[(1, 64, 1.5)]
    out["node cost in degree-1 pixels"] = ((t64 - t1) - f1 * (a64 - a1)) / (64 * 64 - 32 * 32) / f1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--degree-cost", action="store_true",
                    help="only measure the per-degree fragment cost ratios (GPU passes) that cut.py owns")
    ap.add_argument("models", nargs="*", help="extra .slim/.slim2t models")
    ap.add_argument("--sizes", default=",".join(SYNTHETIC), help=f"synthetic models, from {list(SYNTHETIC)}")
    ap.add_argument("--backend", choices=("gpu", "cpu", "both", "none"), default="both")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=5, help="GPU frame pairs per median")
    ap.add_argument("--cpu-repeat", type=int, default=2, help="CPU reference frame pairs per median")
    ap.add_argument("--views", type=int, default=24, help="orbit views for the cut time")
    ap.add_argument("--pixels", type=float, default=None, help="LOD threshold (default: the mode's)")
    ap.add_argument("--mode", choices=("error", "radius"), default="error")
    ap.add_argument("--normal-degrees", type=float, default=None,
                    help="shading bound of the cut in degrees (default: cut.py's; inf: off)")
    ap.add_argument("--zooms", default="1,10", help="views per model: the model spans 1/zoom of the image "
                    "(10: it covers 1/100 of the region)")
    ap.add_argument("--no-bunny", action="store_true", help=f"leave out {BUNNY} (used when present)")
    ap.add_argument("--write-doc", action="store_true", help=f"also rewrite the generated block of {DOC.name}")
    args = ap.parse_args(argv)
    settings = LodSettings(mode=args.mode, pixels=args.pixels, normal_degrees=args.normal_degrees)

    gpu = None
    if args.backend in ("gpu", "both"):
        try:
            gpu = GpuFrames()
        except Exception as exc:  # no bpy, no GL: say so and go on with the CPU
            print(f"(GPU frames unavailable: {exc})")
    use_cpu = args.backend in ("cpu", "both")
    if args.degree_cost:
        if gpu is None:
            print("--degree-cost needs the GPU passes")
            return 1
        for key, value in degree_cost(gpu, args.size, max(args.repeat, 3)).items():
            print(f"{key}: {value}")
        return 0

    models = []
    for name in [s for s in args.sizes.split(",") if s]:
        roots, levels = SYNTHETIC[name]
        models.append((f"torus-{name}", lambda roots=roots, levels=levels: rippled_torus(roots, levels)))
    from slim_addon.core.formats.model_io import load_model

    if not args.no_bunny:
        if BUNNY.exists():
            models.append(("bunny fit", lambda: load_model(BUNNY)))
        else:
            print(f"({BUNNY} not found: run `make bench` once to fit the bunny)")
    zooms = [float(z) for z in args.zooms.split(",") if z]
    for path in args.models:
        models.append((os.path.basename(path), lambda path=path: load_model(path)))

    print(f"LOD {settings.mode} < {settings.threshold} px, {args.size}x{args.size}, full view framed on the leaves")
    if gpu:
        print(f"GPU frames: {gpu.device}, median of {args.repeat} after a warm-up, cut time included")
    print("Frames with and without LOD alternate; where the cut is all leaves (leaves / LOD = 1.0x) "
          "the two columns differ only by noise.")
    rows = []
    for name, make in models:
        t0 = time.perf_counter()
        model = make()
        gen_s = time.perf_counter() - t0
        cutter = LodCutter(model)
        t0 = time.perf_counter()
        cutter.flat
        prep_ms = (time.perf_counter() - t0) * 1e3
        cam = leaf_framing(model, args.size)
        shading_ms = cutter.cut(cam, settings).prepare_ms  # the normal figures (mode 'error'), once
        time_cuts(cutter, [cam] * 3, settings)  # first touch of the layout's pages
        full_times, full_cpu, full_res = time_cuts(cutter, [cam] * 15, settings)
        orbit_times, _, orbit_res = time_cuts(cutter, orbit(model, args.size, args.views), settings)
        nolod_times, _, _ = time_cuts(cutter, [cam] * 5, LodSettings(enabled=False))
        cut = full_res[0]
        leaves = int(model.is_leaf.sum())
        row = {
            "model": name, "nodes": model.node_count, "leaves": leaves, "drawn": cut.drawn,
            "visited": cut.visited, "cut_ms": statistics.median(full_times), "cut_min": min(full_times),
            "cut_cpu": statistics.median(full_cpu),
            "orbit_ms": statistics.median(orbit_times), "orbit_max": max(orbit_times),
            "orbit_drawn": int(statistics.median(r.drawn for r in orbit_res)),
            "leaf_cut_ms": statistics.median(nolod_times), "gen_s": gen_s, "prep_ms": prep_ms,
        }
        row["views"] = []
        for zoom in zooms:
            zcam = leaf_framing(model, args.size, zoom=zoom)
            cutter.clear_cache()
            zcut = cutter.cut(zcam, settings)
            view = {"zoom": zoom, "drawn": zcut.drawn, "model_ratio": model_cost_ratio(model, zcam, zcut)}
            if gpu:
                view["gpu"] = paired_summary(gpu.frame, name, model, zcam, zcut, args.repeat)
            if use_cpu:
                view["cpu"] = paired_summary(cpu_frame, name, model, zcam, zcut, args.cpu_repeat)
            row["views"].append(view)
        if gpu:
            gpu.release(name)
        rows.append(row)
        print(f"  {name}: generated in {gen_s:.1f} s, hierarchy layout {prep_ms:.0f} ms, "
              f"normal figures {shading_ms:.0f} ms, "
              f"cut {row['cut_ms']:.2f} ms ({cut.visited} visited), drawn {cut.drawn}", flush=True)
        del model, cutter

    out: list[str] = []
    out.append('')
    out.append("| model | view | total nodes | leaf nodes | ms without LOD | ms with LOD | speed-up "
               "| by the cost model | #LOD nodes | leaves / LOD | normals off > 2 deg | depth p99 px | IoU | frames |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        for v in r["views"]:
            span = "framed" if v["zoom"] == 1 else f"1/{v['zoom'] ** 2:g} of the region"
            head = (f"| {r['model']} | {span} | {r['nodes']:,} | {r['leaves']:,} ")
            tail = f"| {v['model_ratio']:.2f}x | {v['drawn']:,} | {r['leaves'] / max(v['drawn'], 1):.1f}x "
            kinds = [k for k in ("gpu", "cpu") if k in v]
            for kind in kinds:
                ms_all, ms_lod, normals, iou, depth_px = v[kind]
                label = "GPU passes" if kind == "gpu" else "CPU reference"
                out.append(f"{head}| {ms_all:.0f} | {ms_lod:.0f} | {ms_all / ms_lod:.2f}x {tail}"
                           f"| {100 * (1 - normals):.2f}% | {depth_px:.2f} | {iou:.4f} | {label} |")
            if not kinds:
                out.append(f"{head}| - | - | - {tail}| - | - | - | none |")
    for name, nodes, leaves, ms_all, ms_lod, drawn in PAPER:
        out.append(f"| {name} | framed | {nodes:,} | {leaves:,} | {ms_all:.0f} | {ms_lod:.0f} | {ms_all / ms_lod:.2f}x "
                   f"| - | {drawn:,} | {leaves / drawn:.1f}x | - | - | - | GeForce 7900 GTX (2006) |")

    out.append('')
    out.append(f"Cut times (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores while measuring):")
    out.append('')
    out.append("| model | cut ms, full view: median / min / CPU | cut ms, orbit median / max | drawn, orbit median "
               "| nodes visited | visible leaves, LOD off: ms |")
    out.append("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        out.append(f"| {r['model']} | {r['cut_ms']:.2f} / {r['cut_min']:.2f} / {r['cut_cpu']:.2f} "
                   f"| {r['orbit_ms']:.2f} / {r['orbit_max']:.2f} "
                   f"| {r['orbit_drawn']:,} | {r['visited']:,} | {r['leaf_cut_ms']:.2f} |")
    print("\n".join(out))
    if args.write_doc:
        import datetime

        from slim_verify.docblock import replace_block

        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        device = gpu.device if gpu else "no GPU frames"
        head = (f"Written by `make bench-lod` (`python -m bench.lod --write-doc`) on {stamp}: "
                f"{args.size}x{args.size}, LOD {settings.mode} < {settings.threshold:g} px"
                f"{' (the default)' if args.pixels is None else ''}, GPU frames on "
                f"{device}, CPU reference on {os.cpu_count()} cores; \"with LOD\" includes the cut. Frames with "
                "and without LOD alternate and medians are taken; times swing with the machine's load.")
        replace_block(DOC, DOC_BLOCK, "\n".join([head, *out]))
        print(f"rewrote {DOC}'s generated block")
    return 0


if __name__ == "__main__":
    sys.exit(main())
