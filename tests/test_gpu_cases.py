"""GPU renderer check cases, shared by every Blender the renderer must run in.

The cases (models x cameras) are rendered by the GPU passes and by the
float64 reference ray caster (core/raycast.py), and compared with the
issue's targets (THRESHOLDS). tests/test_gpu_renderer.py runs them in
process with bpy 5.0.1; this module also runs as a script inside other
Blenders and writes its metrics to $SLIM_OUT/gpu_cases.json:

    Blender 4.3:     blender_runner.run_blender(this file)   (Debian trixie chroot)
    (or any bpy:     blender_runner.run_bpy(this file, venv=...))

Under pytest, the tests at the bottom start that run and check its
metrics, and rerun the whole in-process GPU suite (test_gpu_renderer.py,
test_gpu_packing.py) with bpy 4.2 LTS from .venv42; both skip when their
environment is absent. Nothing here needs pytest at import time:
Blender's own Python has none.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
GPU_DOC, GPU_DOC_BLOCK = REPO / "docs" / "GPU.md", "make gpu-accuracy (tests/test_gpu_cases.py --report)"

from slim_addon.core.render import raycast
from slim_verify import shapes
from slim_addon.core.render.solid_light import default_lighting
from slim_addon.core.render.camera import Camera
from slim_addon.core.formats.model_io import load_model
from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_COEFFS, monomial_basis
from slim_addon.core.render.options import RenderOptions

# The issue's verification targets.
MIN_IOU = 0.995
DEPTH_TOLERANCE = 1e-4  # of the model's bounding diagonal
MIN_DEPTH_FRACTION = 0.995
NORMAL_TOLERANCE_DEG = 1.0
MIN_NORMAL_FRACTION = 0.99
# The weight sum W of pass 2 (RENDERING.md), compared on every pixel either
# side hits: float32 (1 - rho^2)^2 is good to ~1e-6 per node.
WEIGHT_TOLERANCE = 1e-3  # absolute, or relative where W > 1
MIN_WEIGHT_FRACTION = 0.995
# Fitted scans: pixels off the depth or normal target, at most this share of
# the hits (and at least 2 allowed). They are rays that graze one node's zero
# set, where float32 and float64 disagree on whether that node has a root
# (docs/GPU.md "Precision"); anything broader is a bug.
MAX_OUTLIER_FRACTION = 1e-4
PERCENTILES = (50, 99, 99.9)

SAMPLE_FILES = ("sphere.slim", "ellipsoid.slim", "planes.slim", "torus.slim", "torus.slim2t")


# ---------------------------------------------------------------- metrics
def buffer_metrics(gpu: dict, ref: dict, diagonal: float) -> dict:
    """How far GPU buffers are from the reference's (both RENDERING.md dicts)."""
    g_mask, r_mask = gpu["mask"], ref["mask"]
    both = g_mask & r_mask
    union = int((g_mask | r_mask).sum())
    depth_err = np.abs(gpu["depth"][both].astype(np.float64) - ref["depth"][both]) / diagonal
    cos = np.einsum("ij,ij->i", gpu["normal"][both].astype(np.float64), ref["normal"][both].astype(np.float64))
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    color_err = np.abs(gpu["color"][both].astype(np.float64) - ref["color"][both])
    # Weights wherever either side hit or blended anything (misses of both are 0 = 0).
    seen = g_mask | r_mask | (gpu["weight"] > 0) | (ref["weight"] > 0)
    w_ref = ref["weight"][seen].astype(np.float64)
    weight_err = np.abs(gpu["weight"][seen].astype(np.float64) - w_ref) / np.maximum(w_ref, 1.0)
    out = {
        "hits_gpu": int(g_mask.sum()),
        "hits_ref": int(r_mask.sum()),
        "iou": float(both.sum() / union) if union else 1.0,
        "depth_ok": float(np.mean(depth_err <= DEPTH_TOLERANCE)) if both.any() else 1.0,
        "normal_ok": float(np.mean(angle <= NORMAL_TOLERANCE_DEG)) if both.any() else 1.0,
        "weight_ok": float(np.mean(weight_err <= WEIGHT_TOLERANCE)) if seen.any() else 1.0,
        "outliers": int(np.count_nonzero((depth_err > DEPTH_TOLERANCE) | (angle > NORMAL_TOLERANCE_DEG))),
        "color_max": float(color_err.max()) if both.any() else 0.0,
        "garbage": garbage(gpu),
    }
    for name, err in (("depth", depth_err), ("normal_deg", angle), ("weight", weight_err)):
        out.update(spread(name, err))
    return out


def spread(name: str, err: np.ndarray) -> dict:
    """Percentiles and the maximum of one error (0 where nothing to compare)."""
    out = {f"{name}_p{p:g}": float(np.percentile(err, p)) if err.size else 0.0 for p in PERCENTILES}
    out[f"{name}_max"] = float(err.max()) if err.size else 0.0
    return out


def garbage(buffers: dict) -> list[str]:
    """What is wrong with the buffers' values: NaN/Inf where none may be,
    non-unit normals, colour outside [0, 1], values on misses."""
    problems = []
    mask = buffers["mask"]
    for name in ("position", "normal", "color", "weight"):
        if not np.all(np.isfinite(buffers[name])):
            problems.append(f"{name} has NaN/Inf")
    depth = buffers["depth"]
    if not np.all(np.isfinite(depth[mask])) or not np.all(np.isposinf(depth[~mask])):
        problems.append("depth is not finite on hits and +inf on misses")
    if mask.any() and np.abs(np.linalg.norm(buffers["normal"][mask], axis=-1) - 1).max() > 1e-4:
        problems.append("normals are not unit")
    if np.any(buffers["color"] < 0) or np.any(buffers["color"] > 1):
        problems.append("colour outside [0, 1]")
    if np.any(buffers["color"][~mask] != 0) or np.any(buffers["position"][~mask] != 0):
        problems.append("misses are not zero")
    if np.any(buffers["weight"] < 0):
        problems.append("negative weight")
    return problems


def failures(m: dict, min_iou: float = MIN_IOU, max_outliers: int | None = None) -> list[str]:
    """The targets a case's metrics miss (empty list: all met). max_outliers:
    the most pixels allowed off the depth or normal target (None: only the
    fractions count)."""
    out = list(m["garbage"])
    if m["hits_ref"] and not m["hits_gpu"]:
        out.append("the GPU drew nothing")
    if m["iou"] < min_iou:
        out.append(f"IoU {m['iou']:.5f} < {min_iou}")
    if m["weight_ok"] < MIN_WEIGHT_FRACTION:
        out.append(f"weight within {WEIGHT_TOLERANCE} on {m['weight_ok']:.5f} < {MIN_WEIGHT_FRACTION}")
    if max_outliers is not None and m["outliers"] > max_outliers:
        out.append(f"{m['outliers']} pixels off the depth/normal target > {max_outliers} (max depth "
                   f"{m['depth_max']:.2e} diag, normal {m['normal_deg_max']:.2f} deg)")
    if m["depth_ok"] < MIN_DEPTH_FRACTION:
        out.append(f"depth within {DEPTH_TOLERANCE} diag on {m['depth_ok']:.5f} < {MIN_DEPTH_FRACTION}")
    if m["normal_ok"] < MIN_NORMAL_FRACTION:
        out.append(f"normal within {NORMAL_TOLERANCE_DEG} deg on {m['normal_ok']:.5f} < {MIN_NORMAL_FRACTION}")
    return out


# ----------------------------------------------------------------- models
def sample(name: str) -> SlimModel:
    return load_model(REPO / "sample_models" / name)


def torus_function(x: np.ndarray, major: float = 1.0, minor: float = 0.4) -> np.ndarray:
    s = np.sum(x * x, axis=-1)
    return (s + major * major - minor * minor) ** 2 - 4 * major * major * (x[..., 0] ** 2 + x[..., 1] ** 2)


def lsq_torus(n: int = 500, degree: int = 3, seed: int = 0, major: float = 1.0, minor: float = 0.4) -> SlimModel:
    """Nodes on a torus, each the least-squares polynomial of the given
    degree fitting the quartic torus function over its support (so degree 3
    nodes have genuine cubic terms and cubic roots)."""
    rng = np.random.default_rng(seed)
    theta, phi = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    ring = major + minor * np.cos(phi)
    centers = np.stack([ring * np.cos(theta), ring * np.sin(theta), minor * np.sin(phi)], axis=1)
    radii = np.full(n, 2.2 * math.sqrt(4 * math.pi ** 2 * major * minor / n))
    u = rng.normal(size=(400, 3))
    u *= rng.uniform(0, 1, (400, 1)) ** (1 / 3) / np.linalg.norm(u, axis=1, keepdims=True)
    basis = monomial_basis(u)[:, :N_COEFFS[degree]]
    values = torus_function(centers[:, None, :] + radii[:, None, None] * u[None], major, minor)
    local = np.linalg.lstsq(basis, values.T, rcond=None)[0].T
    coeffs = np.zeros((n, 20))
    coeffs[:, :local.shape[1]] = local / np.abs(local).max(axis=1, keepdims=True)
    return SlimModel(centers, radii, np.full(n, degree), coeffs).validate()


def concatenate(*models: SlimModel, oriented: bool = True) -> SlimModel:
    return SlimModel(np.concatenate([m.centers for m in models]), np.concatenate([m.radii for m in models]),
                     np.concatenate([m.degrees for m in models]), np.concatenate([m.coeffs for m in models]),
                     oriented=oriented).validate()


def mixed_degree_model() -> SlimModel:
    """Degree 1, 2 and 3 nodes in one model (one cubic shader variant)."""
    planes = shapes.plane_patches(cells=4)
    leaves = planes.subset(planes.is_leaf)
    sphere = shapes.sphere(center=(0.0, 0.0, 1.6), radius=0.5, n_nodes=120, levels=1)
    return concatenate(leaves, sphere.subset(sphere.is_leaf), lsq_torus(300, 3, seed=2))


def unoriented(model: SlimModel, seed: int = 1) -> SlimModel:
    """The same surfaces with random node signs (model.oriented = False)."""
    out = model.copy()
    flip = np.random.default_rng(seed).random(model.node_count) < 0.5
    out.coeffs[flip] *= -1
    out.oriented = False
    return out


def framing(model: SlimModel, width: int, height: int, projection: str = "perspective", **kw) -> Camera:
    lo, hi = model.bounds(leaves_only=True)
    return Camera.framing(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)), width, height,
                          projection=projection, **kw)


def clipped(camera: Camera, model: SlimModel) -> Camera:
    """The camera with an Alt+B-like clipping region through the model: a
    plane facing the camera that removes the near half (the inside shows
    through the cut) and two oblique side planes."""
    lo, hi = model.centers.min(axis=0), model.centers.max(axis=0)
    c, size = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    away = np.subtract(camera.target, camera.eye)
    planes = []
    for n, offset in ((away, 0.02), ((-1.0, 0.3, 0.1), 0.25), ((0.2, -1.0, 0.4), 0.3)):
        n = np.asarray(n, dtype=np.float64) / np.linalg.norm(n)
        planes.append([*n, -float(n @ c) + offset * size])
    return Camera(**{**camera.__dict__, "clip_planes": planes})


def inside_support_camera(model: SlimModel, width: int = 96, height: int = 96) -> Camera:
    """A camera inside a leaf's support sphere, close to the surface."""
    leaf = model.leaf_indices()[0]
    c, r = model.centers[leaf], model.radii[leaf]
    n = c / np.linalg.norm(c)
    up = (0.0, 0.0, 1.0) if abs(n[2]) < 0.9 else (1.0, 0.0, 0.0)
    return Camera(eye=tuple(c + 0.3 * r * n), target=tuple(c - 0.2 * n + np.array([0.05, 0.02, 0.0])), up=up,
                  fov_y_deg=70.0, near=0.01 * r, far=5.0, width=width, height=height)


def near_crossing_camera(projection: str, width: int = 96, height: int = 96) -> Camera:
    """Looking at the unit sphere with the near plane cutting through it."""
    return Camera(projection, eye=(0.2, 0.1, 1.6), target=(0.0, 0.0, 0.0), fov_y_deg=60.0, ortho_height=2.4,
                  near=0.75, far=4.0, width=width, height=height)


@functools.lru_cache(maxsize=None)
def fitted_scan(path: str, tolerance: float) -> SlimModel:
    """A scan fitted at `tolerance` (of the diagonal), once per process."""
    from slim_addon.core.fit import FitOptions, fit_scan
    from slim_addon.core.formats.scan_io import load_scan

    return fit_scan(load_scan(path), FitOptions(tolerance=tolerance))


BLOB_SCAN = REPO / "sample_models" / "blob_scan.ply"
BLOB_TOLERANCE = 3e-3


@dataclass
class Case:
    name: str
    model: SlimModel
    camera: Camera
    options: RenderOptions = field(default_factory=RenderOptions)
    # Pixels allowed off the depth or normal target: none on the analytic
    # and sample models; a few grazing rays on fitted scans.
    max_outliers: int = 0


def cases(quick: bool = False) -> list[Case]:
    """The comparison cases; quick=True is the subset for other Blenders."""
    out = []
    sizes = ((96, 96),) if quick else ((96, 96), (144, 104))
    for name in SAMPLE_FILES:
        model = sample(name)
        for projection in ("perspective", "orthographic"):
            for w, h in sizes:
                out.append(Case(f"{name} {projection} {w}x{h}", model, framing(model, w, h, projection)))
    cubic = lsq_torus(400, 3)
    for projection in ("perspective", "orthographic"):
        out.append(Case(f"cubic torus {projection}", cubic, framing(cubic, 112, 96, projection)))
    sphere = sample("sphere.slim")
    out.append(Case("camera inside a support", sphere, inside_support_camera(sphere)))
    for projection in ("perspective", "orthographic"):
        out.append(Case(f"near plane crossing {projection}", sphere, near_crossing_camera(projection)))
        out.append(Case(f"near plane crossing {projection} no culling", sphere, near_crossing_camera(projection),
                        RenderOptions(backface_culling=False)))
    # Alt+B: every Blender runs one clipping case; the full set all four.
    for projection in ("perspective",) if quick else ("perspective", "orthographic"):
        for culling in (False,) if quick else (True, False):
            cam = clipped(framing(cubic, 112, 96, projection), cubic)
            out.append(Case(f"clipping region {projection}{'' if culling else ' no culling'}", cubic, cam,
                            RenderOptions(backface_culling=culling)))
    if not quick:
        mixed = mixed_degree_model()
        out.append(Case("degrees 1+2+3", mixed, framing(mixed, 128, 128)))
        for degree in (1, 2):
            model = lsq_torus(400, degree, seed=degree)
            out.append(Case(f"lsq torus degree {degree}", model, framing(model, 112, 96)))
        flipped = unoriented(lsq_torus(400, 3, seed=4))
        out.append(Case("unoriented cubic torus", flipped, framing(flipped, 112, 96)))
        torus = sample("torus.slim")
        out.append(Case("torus normal shading", torus, framing(torus, 96, 96), RenderOptions(shading="normal")))
        # The view's clip_end through the middle of the model: cut along each ray.
        for projection in ("perspective", "orthographic"):
            cam = framing(torus, 96, 96, projection)
            centre = float(np.linalg.norm(np.subtract(cam.target, cam.eye)))
            out.append(Case(f"far plane crossing {projection} no culling", torus,
                            Camera(**{**cam.__dict__, "far": centre}), RenderOptions(backface_culling=False)))
        for projection in ("perspective", "orthographic"):
            solid = RenderOptions(shading="solid", base_color=(0.2, 0.4, 0.9), solid=default_lighting())
            out.append(Case(f"torus Blender studio light {projection}", torus, framing(torus, 96, 96, projection),
                            solid))
        blob = fitted_scan(str(BLOB_SCAN), BLOB_TOLERANCE)
        for projection, size in (("perspective", 160), ("orthographic", 128)):
            cam = framing(blob, size, size, projection)
            out.append(Case(f"blob scan fitted at {BLOB_TOLERANCE:g} {projection} {size}", blob, cam,
                            max_outliers=outlier_allowance(size * size)))
    return out


def outlier_allowance(pixels: int) -> int:
    return max(2, int(MAX_OUTLIER_FRACTION * pixels))


# ----------------------------------------------------------------- running
_KEPT: dict = {}  # id(model) -> model: holding each model keeps its id from going to another one


def upload_version(model) -> int:
    """A version for SlimGpuRenderer.model that is the same for one model
    object and never reused by another: a bare id() is, once its model is
    collected, and the renderer then draws the old model's cached upload."""
    return id(_KEPT.setdefault(id(model), model))


def render_gpu(renderer, case: Case, owner=None) -> dict:
    gm = renderer.model(owner if owner is not None else upload_version(case.model), upload_version(case.model),
                        case.model)
    cam = case.camera
    renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), cam.width, cam.height, case.options,
                    clip_planes=cam.clip_planes)
    return renderer.read_buffers()


def run_case(renderer, case: Case) -> dict:
    gpu = render_gpu(renderer, case)
    ref = raycast.render(case.model, case.camera, case.options)
    return buffer_metrics(gpu, ref, case.model.diagonal())


def warm_up_and_report() -> dict:
    """ensure_gpu_context() in a fresh background process, from a scene with
    unusual render settings and no camera: what it left behind."""
    import bpy

    from slim_addon.blender.gpu_context import ensure_gpu_context

    scene = bpy.context.scene
    for obj in [o for o in scene.objects if o.type == "CAMERA"]:
        bpy.data.objects.remove(obj)
    scene.render.engine = "CYCLES"
    scene.render.resolution_x, scene.render.resolution_y = 123, 45
    scene.render.resolution_percentage = 77
    objects, cameras = len(bpy.data.objects), len(bpy.data.cameras)
    ensure_gpu_context()
    import gpu

    gpu.types.GPUTexture((2, 2), format="RGBA32F")  # raises if the context is missing
    r = scene.render
    return {"restored": [r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage] == ["CYCLES", 123, 45, 77],
            "camera_left": scene.camera is not None, "objects_added": len(bpy.data.objects) - objects,
            "cameras_added": len(bpy.data.cameras) - cameras}


def scan_cases(path: str, sizes: list[int]) -> list[Case]:
    """A scan fitted at the default tolerance, framed at each size."""
    from slim_addon.core.defaults import FIT_TOLERANCE

    model = fitted_scan(path, FIT_TOLERANCE)
    return [Case(f"{Path(path).name} fitted at {FIT_TOLERANCE:g} {size}x{size}", model, framing(model, size, size),
                 max_outliers=outlier_allowance(size * size)) for size in sizes]


def accuracy_report(rows: dict[str, dict]) -> str:
    """Markdown: per case, the share within target and the spread (p50 / p99
    / p99.9 / max) of depth (of the diagonal), normal and weight errors."""
    def trio(m, name, fmt):
        return " / ".join(format(m[f"{name}_{k}"], fmt) for k in ("p50", "p99", "p99.9", "max"))

    lines = ["| case | hits | IoU | depth err p50 / p99 / p99.9 / max | normal deg p50 / p99 / p99.9 / max | "
             "weight err p50 / p99 / p99.9 / max | pixels off target |", "|---|---|---|---|---|---|---|"]
    for name, m in rows.items():
        lines.append(f"| {name} | {m['hits_ref']} | {m['iou']:.4f} | {trio(m, 'depth', '.1e')} | "
                     f"{trio(m, 'normal_deg', '.3f')} | {trio(m, 'weight', '.1e')} | {m['outliers']} |")
    return "\n".join(lines)


def report(argv: list[str]) -> None:
    """`python tests/test_gpu_cases.py --report [--scan PLY --sizes 512 1024] [--write-doc]`
    (bpy in this Python): every case, plus the scan, as a Markdown table;
    --write-doc also rewrites docs/GPU.md's generated block (`make gpu-accuracy`)."""
    from slim_addon.blender.gpu_context import ensure_gpu_context
    from slim_addon.blender.gpu_renderer import SlimGpuRenderer

    ensure_gpu_context()
    renderer = SlimGpuRenderer()
    todo = cases()
    if "--scan" in argv:
        at = argv.index("--scan")
        sizes = [512]
        if "--sizes" in argv:
            tail = argv[argv.index("--sizes") + 1:]
            sizes = [int(a) for a in tail[:next((i for i, a in enumerate(tail) if not a.isdigit()), len(tail))]]
        todo += scan_cases(argv[at + 1], sizes)
    rows = {}
    for case in todo:
        rows[case.name] = m = run_case(renderer, case)
        m["failures"] = failures(m, max_outliers=case.max_outliers)
    table = accuracy_report(rows)
    bad = {name: m["failures"] for name, m in rows.items() if m["failures"]}
    verdict = f"{len(rows) - len(bad)} of {len(rows)} cases meet their targets" + (f"; failing: {bad}" if bad else "")
    print(table + "\n\n" + verdict)
    if "--write-doc" in argv:
        import datetime

        import gpu

        from slim_verify.docblock import replace_block

        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        scan = f" plus `{Path(argv[argv.index('--scan') + 1]).name}` fitted at the default tolerance" \
            if "--scan" in argv else ""
        head = (f"Written by `make gpu-accuracy` on {stamp}: every case of `tests/test_gpu_cases.py`{scan}, "
                f"GPU passes on {gpu.platform.renderer_get()} (bpy {bpy_version()}) against the float64 "
                "reference; errors of depth as fractions of the diagonal, normals in degrees, weight sums "
                "(relative where W > 1).")
        replace_block(GPU_DOC, GPU_DOC_BLOCK, "\n".join([head, "", table, "", verdict + "."]))
        print(f"rewrote {GPU_DOC}'s generated block")


def bpy_version() -> str:
    import bpy

    return bpy.app.version_string


def main(argv: list[str]) -> None:
    """Inside Blender: the warm-up check, then every quick case (unless
    --warmup-only); results to $SLIM_OUT/gpu_cases.json."""
    if "--report" in argv:
        return report(argv)
    import bpy

    warmup = warm_up_and_report()
    import gpu

    from slim_addon.blender.gpu_renderer import SlimGpuRenderer

    results = {}
    if "--warmup-only" not in argv:
        renderer = SlimGpuRenderer()
        results = {case.name: run_case(renderer, case) for case in cases(quick=True)}
    out = Path(os.environ["SLIM_OUT"]) / "gpu_cases.json"
    out.write_text(json.dumps({"blender": bpy.app.version_string, "renderer": gpu.platform.renderer_get(),
                               "warmup": warmup, "cases": results}, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main(sys.argv[1:])
else:
    try:
        import pytest
    except ImportError:  # imported inside Blender: no tests to define
        pytest = None

if __name__ != "__main__" and pytest is not None:
    from slim_verify import blender_runner

    def _check_run(run, expect_cases: bool = True) -> None:
        data = run.check().json("gpu_cases.json")
        assert data["warmup"] == {"restored": True, "camera_left": False, "objects_added": 0,
                                  "cameras_added": 0}, data["warmup"]
        assert bool(data["cases"]) == expect_cases, "no cases ran"
        bad = {name: failures(m) for name, m in data["cases"].items() if failures(m)}
        assert not bad, f"Blender {data['blender']}: {bad}"

    def test_warmup_restores_the_scene(tmp_path):
        """bpy 5.0.1 in a fresh process: the warm-up leaves settings and data as they were."""
        _check_run(blender_runner.run_bpy(__file__, "--warmup-only", out_dir=tmp_path / "out"), expect_cases=False)

    import importlib
    import subprocess

    # Pure-Python packages pytest needs; .venv42 has bpy 4.2 but no pytest.
    PYTEST_PACKAGES = ("pytest", "_pytest", "pluggy", "iniconfig", "packaging", "pygments", "py")

    @pytest.mark.bpy42
    def test_gpu_suite_on_bpy42(tmp_path):
        """The in-process GPU tests again, with bpy 4.2 LTS instead of 5.0.1."""
        reason = blender_runner.venv_missing_reason(blender_runner.VENV42)
        if reason:
            pytest.skip(reason)
        shim = tmp_path / "pytest_only"
        shim.mkdir()
        for name in PYTEST_PACKAGES:
            spec = importlib.util.find_spec(name)
            if spec is None or spec.origin is None:
                pytest.skip(f"{name} is not importable here to lend to .venv42")
            origin = Path(spec.origin)
            source = origin.parent if origin.name == "__init__.py" else origin
            (shim / source.name).symlink_to(source)
        home = tmp_path / "home"
        home.mkdir()
        done = subprocess.run(
            [str(blender_runner.VENV42 / "bin" / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider",
             "tests/test_gpu_renderer.py", "tests/test_gpu_packing.py"],
            cwd=REPO, capture_output=True, text=True, timeout=900,
            env={"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(home), "PYTHONPATH": str(shim),
                 "PYTHONDONTWRITEBYTECODE": "1", "LANG": "C.UTF-8"})
        assert done.returncode == 0, f"bpy 4.2 run failed:\n{done.stdout[-6000:]}\n{done.stderr[-3000:]}"
        assert " passed" in done.stdout and "skipped" not in done.stdout.splitlines()[-1], done.stdout[-2000:]

    @pytest.mark.blender_binary
    def test_cases_on_blender_binary(run_blender):
        _check_run(run_blender(__file__))
