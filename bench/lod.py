"""LOD and view-frustum culling benchmark, next to the paper's Table 1.

    .venv/bin/python -m bench.lod                  # synthetic tori up to 1.3 M nodes
    .venv/bin/python -m bench.lod --sizes 1m --backend cpu
    .venv/bin/python -m bench.lod MODEL.slim ...   # your own models too
    make bench-lod                                 # all of them, rewriting docs/LOD.md's figures

For every model, a full 512x512 view framed on its leaves:
- cut time (median and max over an orbit of 24 views, cache cleared every
  frame, i.e. what a moving camera pays), nodes visited and drawn;
- frame time with all leaves and with the LOD cut (cut included), with the
  GPU passes (Blender's gpu module, on the model's screen rectangle as the
  3D view runs them; here Mesa llvmpipe on the CPU cores)
  and/or the float64 CPU reference ray caster, and how close the two
  pictures are (normals within 2 degrees, silhouette IoU).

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


def compare(a: dict, b: dict) -> tuple[float, float]:
    """(fraction of common pixels with normals within 2 degrees, silhouette IoU)."""
    both = a["mask"] & b["mask"]
    union = a["mask"] | b["mask"]
    cos = np.sum(a["normal"][both].astype(float) * b["normal"][both], axis=1)
    ok = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= 2.0
    return float(ok.mean()) if both.any() else float("nan"), float(both.sum() / max(union.sum(), 1))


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
        """ms of one frame and its buffers; the passes run on the model's
        screen rectangle, as the 3D view runs them (crop)."""
        gm = self.renderer.model(name, 0, model)  # uploaded once per model
        args = (gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height)
        ms = self.renderer.render(*args, node_ids=node_ids, timing=True, crop=True)["ms_total"]
        return ms, self.renderer.read_buffers()

    def release(self, name) -> None:
        self.renderer.release(name)


def cpu_frame(name, model, cam, node_ids):
    from slim_addon.core.render.raycast import render_with_stats

    buffers, stats = render_with_stats(model, cam, node_ids=node_ids)
    return stats["ms_total"], buffers


def paired_frames(frame, name, model, cam, cut, repeat: int, best: bool = False):
    """Alternate all-leaves and LOD frames (the machine is shared: load
    swings hit both alike): median ms of each (best: the fastest, since
    interference only ever adds time), LOD including its cut time, and the
    last all-leaves and LOD buffers."""
    frame(name, model, cam, None)  # warm-up: shaders, textures
    frame(name, model, cam, cut.node_ids)
    all_ms, lod_ms = [], []
    for _ in range(repeat):
        ms, img_all = frame(name, model, cam, None)
        all_ms.append(ms)
        ms, img_lod = frame(name, model, cam, cut.node_ids)
        lod_ms.append(ms + cut.cut_ms)
    pick = min if best else statistics.median
    return pick(all_ms), pick(lod_ms), img_all, img_lod


def paired_summary(frame, name, model, cam, cut, repeat: int):
    """(ms all leaves, ms LOD, normals within 2 degrees, IoU)."""
    ms_all, ms_lod, img_all, img_lod = paired_frames(frame, name, model, cam, cut, repeat)
    return (ms_all, ms_lod) + compare(img_all, img_lod)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help="extra .slim/.slim2t models")
    ap.add_argument("--sizes", default=",".join(SYNTHETIC), help=f"synthetic models, from {list(SYNTHETIC)}")
    ap.add_argument("--backend", choices=("gpu", "cpu", "both", "none"), default="both")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=5, help="GPU frame pairs per median")
    ap.add_argument("--cpu-repeat", type=int, default=2, help="CPU reference frame pairs per median")
    ap.add_argument("--views", type=int, default=24, help="orbit views for the cut time")
    ap.add_argument("--pixels", type=float, default=None, help="LOD threshold (default: the mode's)")
    ap.add_argument("--mode", choices=("error", "radius"), default="error")
    ap.add_argument("--write-doc", action="store_true", help=f"also rewrite the generated block of {DOC.name}")
    args = ap.parse_args(argv)
    settings = LodSettings(mode=args.mode, pixels=args.pixels)

    gpu = None
    if args.backend in ("gpu", "both"):
        try:
            gpu = GpuFrames()
        except Exception as exc:  # no bpy, no GL: say so and go on with the CPU
            print(f"(GPU frames unavailable: {exc})")
    use_cpu = args.backend in ("cpu", "both")

    models = []
    for name in [s for s in args.sizes.split(",") if s]:
        roots, levels = SYNTHETIC[name]
        models.append((f"torus-{name}", lambda roots=roots, levels=levels: rippled_torus(roots, levels)))
    for path in args.models:
        from slim_addon.core.formats.model_io import load_model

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
        if gpu:
            row["gpu"] = paired_summary(gpu.frame, name, model, cam, cut, args.repeat)
            gpu.release(name)
        if use_cpu:
            row["cpu"] = paired_summary(cpu_frame, name, model, cam, cut, args.cpu_repeat)
        rows.append(row)
        print(f"  {name}: generated in {gen_s:.1f} s, hierarchy layout {prep_ms:.0f} ms, "
              f"cut {row['cut_ms']:.2f} ms ({cut.visited} visited), drawn {cut.drawn}", flush=True)
        del model, cutter

    out: list[str] = []
    out.append('')
    out.append("| model | total nodes | leaf nodes | ms without LOD | ms with LOD | speed-up | #LOD nodes "
               "| leaves / LOD | normals <= 2 deg | IoU | frames |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        for kind in ("gpu", "cpu"):
            if kind not in r:
                continue
            ms_all, ms_lod, normals, iou = r[kind]
            label = "GPU passes" if kind == "gpu" else "CPU reference"
            out.append(f"| {r['model']} | {r['nodes']:,} | {r['leaves']:,} | {ms_all:.0f} | {ms_lod:.0f} "
                       f"| {ms_all / ms_lod:.2f}x | {r['drawn']:,} | {r['leaves'] / max(r['drawn'], 1):.1f}x "
                       f"| {100 * normals:.2f}% | {iou:.4f} | {label} |")
        if "gpu" not in r and "cpu" not in r:
            out.append(f"| {r['model']} | {r['nodes']:,} | {r['leaves']:,} | - | - | - | {r['drawn']:,} "
                       f"| {r['leaves'] / max(r['drawn'], 1):.1f}x | - | - | none |")
    for name, nodes, leaves, ms_all, ms_lod, drawn in PAPER:
        out.append(f"| {name} | {nodes:,} | {leaves:,} | {ms_all:.0f} | {ms_lod:.0f} | {ms_all / ms_lod:.2f}x "
                   f"| {drawn:,} | {leaves / drawn:.1f}x | - | - | GeForce 7900 GTX (2006) |")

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
