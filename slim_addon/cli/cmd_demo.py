"""`demo [OUTDIR]`: the main job on a bundled sample, as a list of steps.

Each step is a function of the shared DemoContext that returns one summary
line and a dict for the report; STEPS lists them in order: the bundled torus
is loaded, validated and rendered; then the bundled synthetic scan is fitted,
the fit validated, rendered with the CPU reference and the GPU passes,
polygonized, and the mesh rendered with Cycles.  The run writes
OUTDIR/report.json and prints a summary with timings.  The GPU and Cycles
steps are "skipped" (and the demo goes on) only where they cannot run: bpy
is not installed for this interpreter.  Where it is, a failing GPU or
Cycles step fails the demo like any other step: its report says why and the
command exits 1.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.errors import SlimError, SlimInputError
from ..core.formats.model_io import atomic_write_bytes, load_model

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODEL = REPO_ROOT / "sample_models" / "torus.slim"
DEFAULT_SCAN = REPO_ROOT / "sample_models" / "blob_scan.ply"
CYCLES_SCRIPT = Path(__file__).resolve().parent / "cycles_render.py"
CYCLES_SAMPLES = 4
SUBPROCESS_TIMEOUT = 600
DEFAULT_OUTDIR = Path("out") / "demo"


@dataclass
class DemoContext:
    outdir: Path
    model_path: Path
    size: tuple[int, int]
    model: Any = None  # SlimModel once loaded
    scan_path: Path = DEFAULT_SCAN
    fitted: Any = None  # SlimModel fitted to the scan
    fitted_path: Path | None = None
    fitted_camera: Any = None  # core.camera.Camera framing the fit
    camera_path: Path | None = None  # that camera as JSON (width and height included)
    fitted_mask: Any = None  # the CPU reference's coverage of the fit
    mesh_path: Path | None = None
    files: dict[str, str] = field(default_factory=dict)  # what the run wrote


@dataclass
class Step:
    name: str
    run: Callable[[DemoContext], tuple[str, dict]]


DEMO_FIT_TOLERANCE = 3e-3  # of the scan's diagonal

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
    from ..core.render.camera import Camera
    from ..core.formats.image import write_png
    from ..core.render.raycast import render
    from ..core.render.options import RenderOptions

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


def step_fit(ctx: DemoContext) -> tuple[str, dict]:
    from ..core.fit import FitOptions, fit_scan
    from ..core.formats.model_io import save_model
    from ..core.formats.scan_io import load_scan

    scan = load_scan(ctx.scan_path)
    # The bundled scans carry Gaussian noise of ~1e-3 of their diagonal: a
    # tolerance of 3x that fits the shape, not the noise (1e-3 would follow
    # the noise with ~70x the nodes and a rough, speckled surface).
    options = FitOptions(tolerance=DEMO_FIT_TOLERANCE, relative=True)
    ctx.fitted = fit_scan(scan, options)
    ctx.fitted_path = ctx.outdir / f"{ctx.scan_path.stem}_fitted.slim"
    save_model(ctx.fitted, ctx.fitted_path)
    ctx.files["fitted_model"] = str(ctx.fitted_path)
    m = ctx.fitted
    facts = {"scan": str(ctx.scan_path), "points": int(len(scan.points)), "tolerance": options.tolerance,
             "relative": options.relative, "nodes": m.node_count, "leaves": int(m.is_leaf.sum()),
             "model": str(ctx.fitted_path)}
    return (f"{ctx.scan_path.name}: {facts['points']} points -> {facts['nodes']} nodes "
            f"({facts['leaves']} leaves) -> {ctx.fitted_path}"), facts


def step_validate_fit(ctx: DemoContext) -> tuple[str, dict]:
    ctx.fitted.validate()
    return "fitted model is consistent", {"valid": True}


def step_render_fit_cpu(ctx: DemoContext) -> tuple[str, dict]:
    from ..core.render.camera import Camera
    from ..core.formats.image import write_png
    from ..core.render.raycast import render

    width, height = ctx.size
    center, radius = ctx.fitted.bounding_sphere()
    ctx.fitted_camera = Camera.framing(center, radius, width, height)
    ctx.camera_path = ctx.outdir / "fitted_camera.json"
    text = json.dumps({**ctx.fitted_camera.to_json(), "width": width, "height": height}, indent=1) + "\n"
    atomic_write_bytes(ctx.camera_path, text.encode("utf-8"))
    buffers = render(ctx.fitted, ctx.fitted_camera)
    ctx.fitted_mask = buffers["mask"]
    image = ctx.outdir / f"{ctx.fitted_path.stem}_cpu.png"
    write_png(str(image), buffers["color"])
    ctx.files.update(fitted_camera=str(ctx.camera_path), fitted_cpu_image=str(image))
    hits = int(np.count_nonzero(buffers["mask"]))
    return f"{width}x{height}, {hits} surface pixels -> {image}", {"image": str(image), "hit_pixels": hits}


def _run_python(argv: list[str]) -> subprocess.CompletedProcess:
    """This interpreter in a fresh process (bpy's state is global, so the
    Blender work never happens in the demo's own process)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    try:
        return subprocess.run([sys.executable, *argv], cwd=str(REPO_ROOT), env=env, capture_output=True,
                              text=True, errors="replace", timeout=SUBPROCESS_TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise SlimInputError(f"{Path(argv[0]).name} {argv[1] if len(argv) > 1 else ''} ran past "
                             f"{SUBPROCESS_TIMEOUT} s") from None


def bpy_missing_reason() -> str:
    """Why the Blender steps cannot run with this interpreter ('' when they can)."""
    if importlib.util.find_spec("bpy") is None:
        return f"bpy is not installed for {sys.executable}"
    return ""


def _skipped(what: str) -> tuple[str, dict] | None:
    """The result of a Blender step that cannot run here, None where it can."""
    missing = bpy_missing_reason()
    if not missing:
        return None
    reason = f"{what} not available here: {missing}"
    return f"skipped: {reason}", {"skipped": reason}


def _check_ran(what: str, done: subprocess.CompletedProcess) -> None:
    if done.returncode != 0:
        raise SlimError(f"{what} failed (exit code {done.returncode}) although bpy is installed here: "
                        f"{_why_not(done)}")


def _why_not(done: subprocess.CompletedProcess) -> str:
    lines = [line for line in (done.stderr or done.stdout or "").splitlines() if line.strip()]
    return lines[-1].strip() if lines else f"exit code {done.returncode}"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def step_render_fit_gpu(ctx: DemoContext) -> tuple[str, dict]:
    """`render --backend gpu` (blender/gpu_backend.py) in a subprocess."""
    skipped = _skipped("GPU passes")
    if skipped:
        return skipped
    image = ctx.outdir / f"{ctx.fitted_path.stem}_gpu.png"
    buffers_path = ctx.outdir / f"{ctx.fitted_path.stem}_gpu.npz"
    stats_path = ctx.outdir / f"{ctx.fitted_path.stem}_gpu_stats.json"
    width, height = ctx.size
    done = _run_python(["-m", "slim_addon", "render", str(ctx.fitted_path.resolve()), "-o", str(image.resolve()),
                        "--backend", "gpu", "--size", str(width), str(height),
                        "--camera", str(ctx.camera_path.resolve()), "--buffers", str(buffers_path.resolve()),
                        "--stats", str(stats_path.resolve())])
    _check_ran("the GPU passes (render --backend gpu)", done)
    with np.load(buffers_path) as buffers:
        mask = buffers["mask"].astype(bool)
    stats = json.loads(stats_path.read_text(encoding="utf-8"))
    iou = _iou(mask, ctx.fitted_mask)
    ctx.files.update(fitted_gpu_image=str(image), fitted_gpu_buffers=str(buffers_path),
                     fitted_gpu_stats=str(stats_path))
    facts = {"image": str(image), "hit_pixels": int(mask.sum()), "mask_iou_vs_cpu": round(iou, 5),
             "device": stats.get("device"), "ms_total": stats.get("ms_total")}
    return f"{facts['device']}: {facts['hit_pixels']} surface pixels, IoU {iou:.4f} vs CPU -> {image}", facts


def step_polygonize(ctx: DemoContext) -> tuple[str, dict]:
    from ..core.formats.mesh_io import write_mesh
    from ..core.mesh.polygonize import polygonize

    mesh = polygonize(ctx.fitted)
    ctx.mesh_path = ctx.outdir / f"{ctx.fitted_path.stem}_mesh.ply"
    write_mesh(ctx.mesh_path, mesh.vertices, mesh.faces, mesh.normals)
    ctx.files["mesh"] = str(ctx.mesh_path)
    topology = mesh.topology()
    facts = {"mesh": str(ctx.mesh_path), "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
             "cell_size": mesh.cell_size, "polygonize_seconds": round(mesh.stats["seconds"], 4), **topology}
    shape = "watertight" if topology["watertight"] else f"{topology['boundary_edges']} boundary edges"
    return f"{facts['vertices']} vertices, {facts['faces']} faces, {shape} -> {ctx.mesh_path}", facts


def step_render_cycles(ctx: DemoContext) -> tuple[str, dict]:
    """cli/cycles_render.py in a subprocess: Cycles, CPU, few samples."""
    skipped = _skipped("Cycles (bpy)")
    if skipped:
        return skipped
    folder = ctx.outdir / "cycles"
    folder.mkdir(exist_ok=True)
    done = _run_python([str(CYCLES_SCRIPT), str(ctx.mesh_path.resolve()), str(ctx.camera_path.resolve()),
                        str(folder.resolve()), "--samples", str(CYCLES_SAMPLES)])
    _check_ran("the Cycles render (cli/cycles_render.py)", done)
    result = json.loads((folder / "result.json").read_text(encoding="utf-8"))
    iou = _iou(np.load(folder / "alpha.npy") > 0.5, ctx.fitted_mask)
    ctx.files["cycles_image"] = result["image"]
    facts = {**result, "mask_iou_vs_cpu": round(iou, 5)}
    return (f"{result['faces']} faces, {CYCLES_SAMPLES} samples, IoU {iou:.4f} vs the SLIM's CPU render "
            f"-> {result['image']}"), facts


STEPS: list[Step] = [
    Step("load", step_load),
    Step("validate", step_validate),
    Step("render_cpu", step_render_cpu),
    Step("fit", step_fit),
    Step("validate_fit", step_validate_fit),
    Step("render_fit_cpu", step_render_fit_cpu),
    Step("render_fit_gpu", step_render_fit_gpu),
    Step("polygonize", step_polygonize),
    Step("render_cycles", step_render_cycles),
]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("demo", help="run the main job on a bundled sample",
                              description="Load a bundled sample model, validate it, render it with "
                                          "the CPU reference renderer; fit the bundled synthetic scan, "
                                          "validate and render the fit (CPU and GPU), polygonize it and "
                                          "render the mesh with Cycles; write the files and "
                                          "report.json to OUTDIR.")
    p.add_argument("outdir", metavar="OUTDIR", nargs="?", default=str(DEFAULT_OUTDIR),
                   help=f"output folder (default: {DEFAULT_OUTDIR})")
    p.add_argument("--model", default=str(DEFAULT_MODEL), help="model to use (default: sample_models/torus.slim)")
    p.add_argument("--scan", default=str(DEFAULT_SCAN),
                   help="scan to fit (default: sample_models/blob_scan.ply)")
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
    ctx = DemoContext(outdir=outdir, model_path=Path(args.model), size=(width, height), scan_path=Path(args.scan))

    print(f"SLIM demo -> {outdir}")
    report: dict[str, Any] = {"model": str(ctx.model_path), "outdir": str(outdir), "steps": []}
    failed, why = None, ""
    t_total = time.perf_counter()
    for step in STEPS:
        t0 = time.perf_counter()
        try:
            line, facts = step.run(ctx)
            status = "skipped" if facts.get("skipped") else "ok"
        except SlimError as exc:
            line, facts, status, failed, why = str(exc), {"error": str(exc)}, "failed", step.name, str(exc)
        seconds = time.perf_counter() - t0
        report["steps"].append({"name": step.name, "status": status, "seconds": round(seconds, 4), **facts})
        print(f"  {step.name:<14} {seconds:8.2f} s  {'FAILED: ' if status == 'failed' else ''}{line}")
        if failed:
            break
    report["seconds"] = round(time.perf_counter() - t_total, 4)
    report["ok"] = failed is None
    report["files"] = dict(ctx.files)
    report_path = outdir / "report.json"
    atomic_write_bytes(report_path, (json.dumps(report, indent=2, default=str) + "\n").encode("utf-8"))
    print(f"  {'total':<14} {report['seconds']:8.2f} s  report: {report_path}")
    if failed:
        raise SlimError(f"demo step '{failed}' failed: {why} (see {report_path})")
    return 0
