"""Million-node models end to end (issue 17; bench/report.py section "million").

A synthetic 1,310,700-node hierarchy (slim_verify.synthetic.rippled_torus,
12 x 5 patches, 8 levels; --quick: 6 levels) through every stage a user's
model goes through, each timed once (wall seconds, this process):

  .slim save / load / validate        core/formats, core/model
  LOD preparation and a framed cut    core/lod (layout + shading figures once, then per frame)
  GPU upload and bytes per node       blender/gpu_renderer.py (the node texture, RGBA32F)
  Blender import / save / reopen      a fresh bpy 5.0.1 process (tests/blender_scripts/bench_million.py):
                                      the import operator, the first frame in the 3D view's draw path,
                                      save_pre's render geometry, the .blend's size,
                                      reading the model back bit for bit, peak resident memory

Writes docs/SCALING.md's generated block "million (bench/section_million.py)".

    .venv/bin/python -m bench.report --sections million
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

NEEDS_GPU = True
DOC = REPO / "docs" / "SCALING.md"
BLOCK = "million (bench/section_million.py)"
SCRIPT = REPO / "tests" / "blender_scripts" / "bench_million.py"
LEVELS, QUICK_LEVELS = 8, 6
SIZE = 512


def measure(levels: int) -> dict:
    from bench import lod as lod_bench
    from slim_addon.blender.gpu_renderer import SlimGpuRenderer
    from slim_addon.core.formats.model_io import load_model, save_model
    from slim_addon.core.lod.cut import LodCutter
    from slim_verify.synthetic import rippled_torus

    out = {}
    model = rippled_torus((12, 5), levels)
    out["nodes"], out["leaves"] = model.node_count, int(model.is_leaf.sum())
    with tempfile.TemporaryDirectory(prefix="slim-bench-million-") as tmp:
        path = Path(tmp) / "million.slim"
        out["slim save s"] = _seconds(lambda: save_model(model, path))
        out["slim MB"] = path.stat().st_size / 1e6
        out["slim load s"] = _seconds(lambda: load_model(path))
        loaded = load_model(path)
        out["validate s"] = _seconds(loaded.validate)
        cutter = LodCutter(loaded)
        cam = lod_bench.leaf_framing(loaded, SIZE)
        first = cutter.cut(cam)
        out["lod prepare ms"] = first.prepare_ms
        cuts = []
        for _ in range(5):
            cutter.clear_cache()
            cuts.append(cutter.cut(cam).cut_ms)
        out["lod cut ms"], out["lod drawn"] = statistics.median(cuts), first.drawn
        renderer = SlimGpuRenderer()
        start = time.perf_counter()
        gm = renderer.model("million", 0, loaded)
        out["gpu upload s"] = time.perf_counter() - start
        out["gpu bytes per node"] = gm.packing.data.nbytes / loaded.node_count
        renderer.free()
        blender = blender_runner.run_bpy(SCRIPT, path, out_dir=Path(tmp) / "bpy", timeout=3600).check().json()
    out["blender"] = blender
    return out


def _seconds(function) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def block_text(r: dict, stamp: str, cpu: str, gpu_device: str, quick: bool) -> str:
    b = r["blender"]
    lines = [f"Measured {stamp} by `bench/section_million.py`{' --quick' if quick else ''} on {cpu}; GPU "
             f"{gpu_device}; wall seconds, each stage once. Model: {r['nodes']:,} nodes ({r['leaves']:,} leaves).",
             "", "| stage | seconds | size / memory |", "|---|---|---|",
             f"| .slim save | {r['slim save s']:.2f} | {r['slim MB']:.0f} MB |",
             f"| .slim load | {r['slim load s']:.2f} | |",
             f"| validate | {r['validate s']:.2f} | |",
             f"| LOD layout and shading figures (once per model) | {r['lod prepare ms'] / 1e3:.2f} | |",
             f"| LOD cut, framed {SIZE}x{SIZE} (median of 5) | {r['lod cut ms'] / 1e3:.4f} | "
             f"{r['lod drawn']:,} nodes drawn |",
             f"| GPU upload (node texture) | {r['gpu upload s']:.2f} | {r['gpu bytes per node']:.0f} bytes per node |"]
    for name, step in b["steps"].items():
        if name == "start":
            continue
        size = f", file {step['bytes'] / 1e6:.0f} MB" if "bytes" in step else ""
        if "drawn_nodes" in step:
            size += f", {step['drawn_nodes']:,} nodes drawn, {step['covered_pixels']:,} pixels covered"
        lines.append(f"| Blender {b['blender']}: {name} | {step['seconds']:.2f} | peak {step['peak_mb']:,.0f} MB"
                     f"{size} |")
    render = b["render"]
    first = b["steps"].get("first LOD frame in the 3D view's path")
    if first is not None:
        lines += ["", f"Import and first LOD frame together: {b['steps']['import']['seconds'] + first['seconds']:.2f} s "
                      "(issue 17's target: 10 s)."]
    lines += ["", f"The first save made the render geometry ({render['vertices']:,} vertices, {render['faces']:,} "
                  f"faces, {render['generation_seconds']:.1f} s of that save). The reopened file's model equals "
                  f"the .slim {'bit for bit' if b['round_trip_exact'] else 'NOT bit for bit'}. Peak memory is the bpy "
                  f"process's resident high-water mark; with an empty file it was {b['steps']['start']['peak_mb']:,.0f} MB."]
    return "\n".join(lines)


def run(page, plan, fitted, gpu_device) -> None:
    r = measure(QUICK_LEVELS if plan.quick else LEVELS)
    page.results["million"] = r
    text = block_text(r, page.stamp, page.cpu, gpu_device, plan.quick)
    page.add("## Million-node models end to end", "", text, "")
    if not plan.quick:
        from slim_verify.docblock import replace_block

        replace_block(DOC, BLOCK, text)
