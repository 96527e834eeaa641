"""`demo [OUTDIR]`: the main job on a bundled sample, as a list of steps.

Each step is a function of the shared DemoContext that returns one summary
line and a dict for the report; STEPS lists them in order (later issues add
fitting, GPU rendering and polygonizing here).  The run writes OUTDIR/report.json
and prints a summary with timings.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.errors import SlimError, SlimInputError
from ..core.io import atomic_write_bytes, load_model

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODEL = REPO_ROOT / "sample_models" / "torus.slim"
DEFAULT_OUTDIR = Path("out") / "demo"


@dataclass
class DemoContext:
    outdir: Path
    model_path: Path
    size: tuple[int, int]
    model: Any = None  # SlimModel once loaded
    files: dict[str, str] = field(default_factory=dict)  # what the run wrote


@dataclass
class Step:
    name: str
    run: Callable[[DemoContext], tuple[str, dict]]


def step_load(ctx: DemoContext) -> tuple[str, dict]:
    if not ctx.model_path.is_file():
        raise SlimInputError(f"sample model {ctx.model_path} not found (pass --model)")
    ctx.model = load_model(ctx.model_path)
    m = ctx.model
    facts = {"path": str(ctx.model_path), "nodes": m.node_count, "leaves": int(m.is_leaf.sum()),
             "levels": int(m.levels.max()) + 1 if m.node_count else 0}
    return f"{ctx.model_path.name}: {facts['nodes']} nodes, {facts['leaves']} leaves, {facts['levels']} levels", facts


def step_validate(ctx: DemoContext) -> tuple[str, dict]:
    ctx.model.validate()
    return "model is consistent", {"valid": True}


def step_render_cpu(ctx: DemoContext) -> tuple[str, dict]:
    # Imported here so `info`/`validate` never depend on the renderer.
    from ..core.camera import Camera
    from ..core.image import write_png
    from ..core.raycast import render
    from ..core.render_options import RenderOptions

    width, height = ctx.size
    lo, hi = ctx.model.bounds(leaves_only=True)
    center, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    camera = Camera.framing(center, radius, width, height)
    buffers = render(ctx.model, camera, RenderOptions())
    image = ctx.outdir / f"{ctx.model_path.stem}_cpu.png"
    write_png(str(image), buffers["color"])
    ctx.files["cpu_image"] = str(image)
    hits = int(np.count_nonzero(buffers["mask"]))
    facts = {"image": str(image), "width": width, "height": height, "hit_pixels": hits,
             "camera": camera.to_json()}
    return f"{width}x{height}, {hits} surface pixels -> {image}", facts


STEPS: list[Step] = [
    Step("load", step_load),
    Step("validate", step_validate),
    Step("render_cpu", step_render_cpu),
]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("demo", help="run the main job on a bundled sample",
                              description="Load a bundled sample model, validate it, render it with "
                                          "the CPU reference renderer; write the image and "
                                          "report.json to OUTDIR.")
    p.add_argument("outdir", metavar="OUTDIR", nargs="?", default=str(DEFAULT_OUTDIR),
                   help=f"output folder (default: {DEFAULT_OUTDIR})")
    p.add_argument("--model", default=str(DEFAULT_MODEL), help="model to use (default: sample_models/torus.slim)")
    p.add_argument("--size", nargs=2, type=int, default=(512, 512), metavar=("W", "H"),
                   help="image size in pixels (default: 512 512)")
    p.set_defaults(run=run)


def run(args) -> int:
    width, height = args.size
    if not (1 <= width <= 16384 and 1 <= height <= 16384):
        raise SlimInputError(f"--size must be 1..16384 pixels a side, got {width} {height}")
    outdir = Path(args.outdir)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SlimInputError(f"cannot create output folder {outdir}: {exc.strerror or exc}") from None
    ctx = DemoContext(outdir=outdir, model_path=Path(args.model), size=(width, height))

    print(f"SLIM demo -> {outdir}")
    report: dict[str, Any] = {"model": str(ctx.model_path), "outdir": str(outdir), "steps": []}
    failed = None
    t_total = time.perf_counter()
    for step in STEPS:
        t0 = time.perf_counter()
        try:
            line, facts = step.run(ctx)
            status = "ok"
        except SlimError as exc:
            line, facts, status, failed = str(exc), {"error": str(exc)}, "failed", step.name
        seconds = time.perf_counter() - t0
        report["steps"].append({"name": step.name, "status": status, "seconds": round(seconds, 4), **facts})
        print(f"  {step.name:<12} {seconds:8.2f} s  {'' if status == 'ok' else 'FAILED: '}{line}")
        if failed:
            break
    report["seconds"] = round(time.perf_counter() - t_total, 4)
    report["ok"] = failed is None
    report["files"] = dict(ctx.files)
    report_path = outdir / "report.json"
    atomic_write_bytes(report_path, (json.dumps(report, indent=2, default=str) + "\n").encode("utf-8"))
    print(f"  {'total':<12} {report['seconds']:8.2f} s  report: {report_path}")
    if failed:
        raise SlimInputError(f"demo step '{failed}' failed (see {report_path})")
    return 0
