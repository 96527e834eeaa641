"""GPU passes against the float64 CPU reference: a Markdown table.

    .venv/bin/python bench/render.py [--size 512] [--repeats 10] [--leaves 5000 25000 200000]
                                     [--cpu-repeats 1] [--no-cpu] [--json OUT.json]

Models are synthetic rippled tori (slim_verify/synthetic.py: osculating
quadrics of an analytic surface, support radius 1.5x the patch's half
diagonal), drawn at their leaves, framed by Camera.framing. Per model:

- GPU ms/frame: median of `--repeats` frames after two warm-up frames, each
  frame = the three passes + a read-back of the shaded colour (which waits
  for the GPU); also the process CPU time per frame (llvmpipe's threads
  included), which other load on a shared machine does not inflate.
- ms per pass: median over frames that wait for the GPU after each pass.
- raster limit: the same instanced quads, targets, blend and depth states
  with a trivial fragment shader (and pass 3), same measurement: its pass 1
  writes a depth of its own under LESS like the real one, and its pass 2 is
  depth-tested against the real pass 1 of the same frame, so it rasterizes
  and keeps the fragments the real pass 2 does (SlimGpuRenderer.render,
  raster_only). Also the fragments pass 2 keeps past the depth test
  (millions: the raster-limit pass 2 adds 1 per fragment to its weight).
- CPU reference: core.raycast.render on the same camera.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from slim_addon.core.render import raycast
from slim_addon.core.render.camera import Camera
from slim_verify.synthetic import rippled_torus

# (theta, phi) root patches and levels giving about 5K, 25K and 200K leaves.
MODEL_SHAPES = {5000: ((20, 4), 4), 25000: ((25, 16), 4), 200000: ((50, 16), 5)}


def synthetic_model(leaves: int):
    """The rippled torus whose leaf count is closest to `leaves`."""
    best = min(MODEL_SHAPES, key=lambda k: abs(math.log(k / leaves)))
    roots, levels = MODEL_SHAPES[best]
    if abs(math.log(best / leaves)) > 0.2:
        levels = max(1, round(math.log(leaves / (roots[0] * roots[1]), 4)) + 1)
    return rippled_torus(roots=roots, levels=levels)


def frame_camera(model, size: int) -> Camera:
    lo, hi = model.bounds(leaves_only=True)
    return Camera.framing(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)), size, size)


def time_frames(renderer, gm, cam, repeats: int, raster_only: bool = False) -> dict:
    args = (gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height)
    for _ in range(2):  # warm-up: shader compilation, target allocation
        renderer.render(*args, raster_only=raster_only)
        renderer.read_color()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        renderer.render(*args, raster_only=raster_only)
        renderer.read_color()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    passes = {"pass1": [], "pass2": [], "pass3": []}
    cpu_passes = {"pass1": [], "pass2": [], "pass3": []}
    for _ in range(max(3, repeats // 2)):
        stats = renderer.render(*args, timing=True, raster_only=raster_only)
        for key in passes:
            passes[key].append(stats["ms_per_pass"][key])
            cpu_passes[key].append(stats["cpu_ms_per_pass"][key])
    return {"ms": statistics.median(wall), "cpu_ms": statistics.median(cpu),
            "ms_per_pass": {k: statistics.median(v) for k, v in passes.items()},
            "cpu_ms_per_pass": {k: statistics.median(v) for k, v in cpu_passes.items()}}


def raster_fragments(renderer) -> float:
    """Fragments past pass 2's depth test in the last raster-limit frame, in
    millions (its pass 2 blends alpha 1 per fragment into the weight)."""
    from slim_addon.blender.gpu_targets import read_rgba

    t = renderer._targets
    return float(read_rgba(t.fb_pass2, 0, t.width, t.height)[..., 3].sum(dtype=np.float64)) / 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--leaves", type=int, nargs="+", default=[5000, 25000, 200000])
    parser.add_argument("--cpu-repeats", type=int, default=1)
    parser.add_argument("--no-cpu", action="store_true", help="skip the CPU reference")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.size < 16:
        parser.error("--repeats must be >= 1 and --size >= 16")

    import bpy  # noqa: F401  (makes the gpu module importable)
    import gpu

    from slim_addon.blender.gpu_context import ensure_gpu_context
    from slim_addon.blender.gpu_renderer import SlimGpuRenderer

    ensure_gpu_context()
    device = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"
    threads = os.environ.get("LP_NUM_THREADS", str(os.cpu_count()))
    print(f"device: {device}; {os.cpu_count()} CPU cores, llvmpipe threads {threads}; "
          f"{platform.python_implementation()} {platform.python_version()}; "
          f"load average before: {os.getloadavg()[0]:.2f}", flush=True)
    renderer = SlimGpuRenderer()
    rows = []
    for leaves in args.leaves:
        model = synthetic_model(leaves)
        cam = frame_camera(model, args.size)
        gm = renderer.model(("bench", leaves), 0, model)
        slim = time_frames(renderer, gm, cam, args.repeats)
        raster = time_frames(renderer, gm, cam, args.repeats, raster_only=True)
        raster["fragments_per_pass_m"] = raster_fragments(renderer)
        cpu_ms = cpu_cpu_ms = None
        if not args.no_cpu:
            times, cpu_times = [], []
            for _ in range(args.cpu_repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                raycast.render(model, cam)
                times.append((time.perf_counter() - t0) * 1e3)
                cpu_times.append((time.process_time() - c0) * 1e3)
            cpu_ms, cpu_cpu_ms = statistics.median(times), statistics.median(cpu_times)
        rows.append({"leaves": int(model.is_leaf.sum()), "nodes": model.node_count, "gpu": slim,
                     "raster": raster, "cpu_reference_ms": cpu_ms, "cpu_reference_cpu_ms": cpu_cpu_ms})
        renderer.release(("bench", leaves))
        print(f"  done {rows[-1]['leaves']} leaves", file=sys.stderr, flush=True)

    print()
    print(f"{args.size}x{args.size} frames, median of {args.repeats} after warm-up, each ending with a read-back.")
    print("Wall ms on a shared machine; 'cpu' = process CPU ms per frame (all llvmpipe threads).")
    print()
    print("| model | nodes (leaves drawn) | GPU ms/frame (cpu) | CPU reference ms (cpu) | CPU/GPU wall (cpu) | "
          "pass 1 / 2 / 3 ms | raster limit ms/frame (cpu) | SLIM/raster wall (cpu) | pass-2 fragments past depth |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        g, r = row["gpu"], row["raster"]
        cpu, cpu_cpu = row["cpu_reference_ms"], row["cpu_reference_cpu_ms"]
        ref = f"{cpu:.0f} ({cpu_cpu:.0f})" if cpu else "-"
        ratio = f"{cpu / g['ms']:.1f}x ({cpu_cpu / g['cpu_ms']:.1f}x)" if cpu else "-"
        p = g["ms_per_pass"]
        print(f"| rippled torus | {row['nodes']} ({row['leaves']}) | {g['ms']:.1f} ({g['cpu_ms']:.1f}) | {ref} | "
              f"{ratio} | {p['pass1']:.1f} / {p['pass2']:.1f} / {p['pass3']:.1f} | "
              f"{r['ms']:.1f} ({r['cpu_ms']:.1f}) | {g['ms'] / r['ms']:.2f} ({g['cpu_ms'] / r['cpu_ms']:.2f}) | "
              f"{r['fragments_per_pass_m']:.2f}M |")
    print()
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"device": device, "size": args.size, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
