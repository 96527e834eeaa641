"""SLIM objects in Blender's own renders (bench/report.py section "renders").

For the bunny fit and a synthetic model of about 250K leaves
(slim_verify.synthetic.rippled_torus, 7 levels), at the default render
resolution: a fresh bpy 5.0.1 process (as `blender -b` would run a farm job)
imports the model, renders frames 1..3 with Workbench (F12's path:
render_pre generates the render geometry before frame 1, later frames reuse
it), and saves the file with and without the render rows, compressed and
not. Reported: the render mesh, its generation time, the first frame
(generation included) and the later frames, and what the render rows add
to the .blend per vertex. --quick uses a 5-level synthetic model and 128x128.

    .venv/bin/python -m bench.report --quick --sections renders --out /tmp/b/benchmarks.md
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from slim_verify import blender_runner
from slim_verify.blender_runner import REPO

NEEDS_GPU = False
SCRIPT = REPO / "tests" / "blender_scripts" / "bench_renders.py"
FRAMES = 3


def _models(plan, fitted, workdir: Path) -> list[tuple[str, Path]]:
    from slim_addon import api
    from slim_verify.synthetic import rippled_torus

    models = []
    bunny = fitted.get("bunny") or REPO / "out" / "bench" / "models" / "bunny_fit.slim"
    if Path(bunny).exists():
        models.append(("bunny fit", Path(bunny)))
    levels = 5 if plan.quick else 7
    synthetic = workdir / f"rippled_torus_{levels}.slim"
    api.save(rippled_torus(levels=levels), synthetic)
    models.append((f"rippled torus, {levels} levels", synthetic))
    return models


def _row(label: str, r: dict) -> list[str]:
    frames = r["frame_seconds"]
    later = sum(frames[1:]) / max(len(frames) - 1, 1)
    sizes = r["file_bytes"]
    per_vertex = {c: (sizes[f"with_render_rows_compressed_{c}"] - sizes[f"without_compressed_{c}"]) / max(r["vertices"], 1)
                  for c in (False, True)}
    return [label, f"{r['nodes']:,}", f"{r['leaves']:,}", f"{r['vertices']:,}", f"{r['faces']:,}",
            f"{r['expected_error'] / r['diagonal'] * 1e3:.3f}", f"{r['generation_seconds']:.2f}",
            f"{frames[0]:.2f}", f"{later:.2f}", f"{per_vertex[False]:.0f} / {per_vertex[True]:.0f}"]


def run(page, plan, fitted, gpu_device) -> None:
    from bench.report import table
    from bench.svgplot import Series

    size = 128 if plan.quick else 256
    rows, results = [], {}
    with tempfile.TemporaryDirectory(prefix="slim-bench-renders-") as tmp:
        workdir = Path(tmp)
        for label, path in _models(plan, fitted, workdir):
            out = workdir / label.replace(" ", "_").replace(",", "")
            run_ = blender_runner.run_bpy(SCRIPT, path, size, FRAMES, "BLENDER_WORKBENCH", 0.0,
                                          out_dir=out, timeout=3600).check()
            r = run_.json()
            results[label] = r
            rows.append(_row(label, r))
    page.results["renders"] = results
    page.add("## Renders: SLIM objects in Blender's own renders", "",
             f"A fresh bpy {next(iter(results.values()))['blender'] if results else ''} process per model, as "
             f"`blender -b` runs a farm job: import, then frames 1..{FRAMES} with Workbench at {size}x{size} "
             "(bpy.ops.render.render, so the render_pre handler generates the render geometry at the default render "
             "resolution before frame 1 and later frames reuse it; docs/BLENDER.md). Error: the render mesher's "
             "expected error, in 1/1000 of the diagonal. File cost: bytes the render rows add to the .blend per "
             "render vertex (positions, triangles and the carrier's node attributes, which span those rows: 208 bytes "
             "of zeros per row), uncompressed / compressed. "
             f"Machine: {page.cpu}; times are wall seconds.", "",
             *table(["model", "nodes", "leaves", "render vertices", "triangles", "error (1/1000 diag)",
                     "generation s", "first frame s", "later frames s", "file bytes per render vertex"], rows), "")
    if results:
        series = [Series(label, [(float(i + 1), s) for i, s in enumerate(r["frame_seconds"])])
                  for label, r in results.items()]
        page.plot("renders_frame_seconds", series, title="Renders: seconds per frame (frame 1 generates the mesh)",
                  caption=page.caption(page.cpu, "bench/report.py renders"), xlabel="frame",
                  ylabel="wall seconds (Workbench, generation included)", logx=False)
