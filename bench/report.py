"""Error against run time for the whole pipeline: one run, one page.

    make bench                                   # the full, documented set -> docs/benchmarks.md
    make bench SECTIONS=frames,renders           # those sections again: only their blocks are rewritten
    .venv/bin/python -m bench.report [--quick] [--out PAGE.md] [--sections fit,polygonize,render,lod,...]

Runs, in this order and in this one process (fits in child processes):

1. fit: SLIM fits of the bunny and the armadillo (../shared/scans) at four
   tolerances, Screened Poisson (Open3D) at four depths, the same distances
   for both (bench/fit.py);
2. polygonize: the sparse polygonizer against dense marching cubes on the
   same field (scikit-image), on the analytic sphere and torus samples and on
   the bunny fit of step 1 (bench/polygonize.py);
3. render: GPU passes (Blender's gpu module) against the float64 reference
   ray caster: frame time, the reference's time, the raster limit (trivial
   shader on the same quads) and the image error, per model and resolution
   (bench/render.py);
4. the sections in bench/section_NAME.py, in name order: frames, lod (frame
   time and image error against the LOD threshold and its shading bound),
   render_mesh, renders, scale, scans.

It writes the Markdown page, its SVG plots (in a folder named after the
page: docs/benchmarks/) and results.json with every figure. Every table and
plot states the device and the date of this run. --quick runs a reduced set
(minutes) and writes to out/bench/ unless --out is given; it is for
checking the machinery, not for publishing.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent

from bench import fit as fit_bench
from bench import machine, svgplot
from bench.svgplot import Series
from slim_addon.core.defaults import FIT_TOLERANCE
from slim_verify.docblock import END, begin_marker, replace_block

CORE_SECTIONS = ("fit", "polygonize", "render")
# Further sections are modules bench/section_NAME.py, found by name; each has
# NEEDS_GPU (bool) and run(page, plan, fitted, gpu_device) and runs after the
# core ones, in name order.
PLUGIN_SECTIONS = tuple(sorted(p.stem[len("section_"):] for p in BENCH.glob("section_*.py")))
SECTIONS = CORE_SECTIONS + PLUGIN_SECTIONS
README_BLOCK = "make bench (bench/report.py)"  # README.md's figures, rewritten by a full run
SCANS = {"bunny": "bunny/bun_zipper.ply", "armadillo": "armadillo.obj"}
RENDER_LEAVES = (5000, 25000, 200000)  # synthetic rippled tori (bench/render.py)


@dataclass(frozen=True)
class Plan:
    tolerances: tuple[float, ...] = (4e-3, 2e-3, 1e-3, 5e-4)
    depths: tuple[int, ...] = (6, 7, 8, 9)
    views: int = 14  # invented-surface views per fit
    scans: tuple[str, ...] = ("bunny", "armadillo")
    poly_divisions: tuple[int, ...] = (48, 96, 192)
    render_sizes: tuple[int, ...] = (256, 512, 1024)
    render_leaves: tuple[int, ...] = RENDER_LEAVES
    repeats: int = 10
    lod_models: tuple[str, ...] = ("torus-327k",)
    lod_thresholds: tuple[float, ...] = (0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
    lod_repeats: int = 5
    keep_tolerance: float = FIT_TOLERANCE  # this fit of each scan goes on to the other sections
    quick: bool = False  # the reduced set: sections size their own work down


QUICK = Plan(tolerances=(4e-3, 2e-3), depths=(6, 7), views=4, scans=("bunny",), poly_divisions=(32, 64),
             render_sizes=(128, 256), render_leaves=(5000,), repeats=3, lod_models=("torus-327k",),
             lod_thresholds=(0.1, 1.0, 10.0), lod_repeats=2, keep_tolerance=2e-3, quick=True)


class Page:
    """The Markdown page, its plots and the raw results, written at the end."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.plot_dir = path.with_suffix("")
        self.lines: list[str] = []
        # README's figures (defaults and worst cases), per section: the core
        # sections' go in README_BLOCK on a full run, each further section's
        # in its own README block, rewritten by any run of that section.
        self.readme_parts: dict[str, list[str]] = {}
        self._current: str = ""
        self.results: dict = {}
        self.sections: list[str] = []  # the sections this run measured, in page order
        self.stamp = machine.today()
        self.cpu = machine.cpu_text()

    @property
    def readme(self) -> list[str]:
        """The README lines of the section being measured (sections do `page.readme += [...]`)."""
        return self.readme_parts.setdefault(self._current, [])

    @readme.setter
    def readme(self, lines: list[str]) -> None:
        self.readme_parts[self._current] = list(lines)

    def add(self, *lines: str) -> None:
        self.lines.extend(lines)

    def caption(self, device: str, script: str) -> str:
        return f"{device}\n{self.stamp}; {script}"

    def plot(self, name: str, series, **kw) -> None:
        path = svgplot.line_plot(self.plot_dir / f"{name}.svg", series, **kw)
        rel = path.relative_to(self.path.parent)
        self.add("", f"![{kw['title']}]({rel.as_posix()})", "")

    def section(self, name: str):
        """Marks what `name`'s section adds as the page's generated block
        `bench section NAME`, stamped with this run, so a later run of some
        sections alone (--sections) rewrites only their blocks."""
        page = self

        class _Block:
            def __enter__(self):
                page.add(begin_marker(section_block(name)), "",
                         f"*Section `{name}`: measured {page.stamp} on {page.cpu}; {machine.load_text()}.*", "")
                page.sections.append(name)
                page._current = name

            def __exit__(self, *exc):
                page.add("", END)
                page._current = ""
                return False

        return _Block()

    def write(self, whole: bool = True) -> None:
        """The whole page, or (whole=False, the page already there) only the
        blocks of the sections this run measured: the others keep theirs."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.plot_dir.mkdir(parents=True, exist_ok=True)
        results = self.plot_dir / "results.json"
        if whole or not self.path.exists():
            atomic_write_text(self.path, "\n".join(self.lines) + "\n")
            atomic_write_text(results, json.dumps(self.results, indent=1, default=float) + "\n")
            return
        text = "\n".join(self.lines)
        for name in self.sections:
            block = section_block(name)
            begin = text.index(begin_marker(block)) + len(begin_marker(block))
            body = text[begin:text.index(END, begin)]
            if begin_marker(block) not in self.path.read_text(encoding="utf-8"):  # a section new to the page
                atomic_write_text(self.path, self.path.read_text(encoding="utf-8").rstrip("\n") + "\n\n"
                                  + begin_marker(block) + "\n" + END + "\n")
            replace_block(self.path, block, body)
        old = json.loads(results.read_text()) if results.exists() else {}
        atomic_write_text(results, json.dumps({**old, **self.results}, indent=1, default=float) + "\n")


def write_readme(readme: Path, page: Page, whole: bool) -> None:
    """README's figures from this run: on a full run README_BLOCK gets the
    core sections' lines; each further section with lines gets its own block
    (`bench section NAME`, added after README_BLOCK when new), so a run of
    that section alone keeps README current."""
    if whole:
        core = [line for name in CORE_SECTIONS for line in page.readme_parts.get(name, [])]
        replace_block(readme, README_BLOCK,
                      "\n".join([f"From the `make bench` run of {page.stamp} on {page.cpu}; every figure below is "
                                  "this run's, the defaults and the worst cases included. Details: "
                                  "[docs/benchmarks.md](docs/benchmarks.md).", "", *core]))
    for name in page.sections:
        lines = page.readme_parts.get(name)
        if name in CORE_SECTIONS or not lines:
            continue
        block = section_block(name)
        text = readme.read_text(encoding="utf-8")
        if begin_marker(block) not in text:
            end = text.index(END, text.index(begin_marker(README_BLOCK))) + len(END)
            atomic_write_text(readme, text[:end] + "\n\n" + begin_marker(block) + "\n" + END + text[end:])
        replace_block(readme, block, "\n".join([f"*From the `make bench` run of section `{name}`, {page.stamp} "
                                                  f"on {page.cpu}.*", "", *lines]))
    print(f"rewrote README.md's benchmark figures ({'all sections' if whole else ', '.join(page.sections)})",
          flush=True)


def section_block(name: str) -> str:
    return f"bench section {name}"


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def fmt(value, spec: str = ".2f") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


# ===================================================================== fit
def fit_section(page: Page, plan: Plan, models_dir: Path) -> dict[str, Path]:
    """Fit rows per scan; returns the 1e-3 SLIM models saved for the later sections."""
    have_poisson = _imports("open3d", "Screened Poisson")
    page.add("## Fitting: error against fit time", "",
             "Distances in 1/1000 of the scan's bounding-box diagonal (the default tolerance), from every scan "
             "point to the surface: SLIM's *rendered* surface (along the point's normal line), Poisson's mesh "
             "(closest point, which favours Poisson). *Invented*: surface far from any scan point (SLIM: "
             f"every pixel of {plan.views} rendered 256x256 views; Poisson: 300k samples of its mesh), max and the "
             "share beyond 3/1000. CPU seconds are process time of the fit alone (the steadier figure on a shared "
             "machine); every fit runs in a fresh child process, so peak MB includes Python's baseline. "
             "Screened Poisson is Open3D's `create_from_point_cloud_poisson` with the scan's own normals.",
             "", f"Device: {page.cpu}. Measured {page.stamp}.", "")
    saved, series = {}, {}
    for short in plan.scans:
        path = fit_bench.SCANS / SCANS[short]
        if not path.exists():
            page.add(f"*{short}: {path} is missing here; skipped.*", "")
            continue
        rows = []
        for tol in plan.tolerances:
            save = models_dir / f"{short}_fit.slim" if tol == plan.keep_tolerance else None
            rows.append(fit_bench._in_child(fit_bench.slim_job, str(path), tol, plan.views, 3,
                                            str(save) if save else None))
            if save:
                saved[short] = save
            _progress(f"fit {short} SLIM tol {tol:g}: {rows[-1]['cpu']:.1f} s CPU, {rows[-1]['nodes']} nodes")
        if have_poisson:
            for depth in plan.depths:
                rows.append(fit_bench._in_child(fit_bench.poisson_job, str(path), depth))
                _progress(f"fit {short} Poisson depth {depth}: {rows[-1]['cpu']:.1f} s CPU")
        page.results.setdefault("fit", {})[short] = rows
        page.add(f"### {short} ({SCANS[short]})", "", fit_bench.table(rows), "", fit_summary(short, rows, plan), "")
        series[f"SLIM {short}"] = [r for r in rows if r["method"] == "SLIM"]
        if have_poisson:
            series[f"Poisson {short}"] = [r for r in rows if r["method"] == "Poisson"]
    readme_rows = [[short, f"SLIM {r['setting']}" + (" (default)" if r["tolerance"] == FIT_TOLERANCE else ""),
                    fmt(r["cpu"], ".1f") + " s", f"{r['nodes']:,}", fmt(r["p99"]), fmt(r["max"]), fmt(r.get("inv_max"))]
                   if r["method"] == "SLIM" else
                   [short, f"Screened Poisson {r['setting']}", fmt(r["cpu"], ".1f") + " s", "-", fmt(r["p99"]),
                    fmt(r["max"]), fmt(r.get("inv_max"))]
                   for short, rows in page.results.get("fit", {}).items() for r in rows]
    if readme_rows:
        page.readme += ["**Fitting** (distances from every scan point to the rendered surface, in 1/1000 of the "
                        "diagonal; *invented*: the farthest surface pixel from the scan):", "",
                        *table(["scan", "method", "CPU", "nodes", "p99", "max", "invented max"], readme_rows), ""]
    if series:
        page.plot("fit_error_vs_time", fit_bench.error_series(series),
                  title="Fit: scan -> surface error against fit time",
                  caption=page.caption(page.cpu, "bench/report.py fit"),
                  xlabel="CPU seconds of the fit", ylabel="p99 (solid) / max (dashed), 1/1000 diag")
    if not have_poisson:
        page.add("*Screened Poisson rows are missing: open3d does not import (`make bench` installs it).*", "")
    return saved


def fit_summary(short: str, rows: list[dict], plan: Plan) -> str:
    """One sentence from this run's rows: the kept SLIM fit against the Poisson depth nearest its CPU time."""
    slim = next((r for r in rows if r["method"] == "SLIM" and r["tolerance"] == plan.keep_tolerance), None)
    poisson = [r for r in rows if r["method"] == "Poisson"]
    if slim is None:
        return ""
    text = (f"*{short}:* SLIM at {plan.keep_tolerance:g} of the diagonal: {slim['nodes']:,} nodes in "
            f"{slim['cpu']:.1f} s CPU, p99 {slim['p99']:.2f}, max {slim['max']:.2f}, invented max "
            f"{fmt(slim.get('inv_max'))}")
    if poisson:
        near = min(poisson, key=lambda r: abs(math.log(r["cpu"] / slim["cpu"])))
        text += (f"; Poisson {near['setting']} ({near['cpu']:.1f} s CPU): p99 {near['p99']:.2f}, max "
                 f"{near['max']:.2f}, invented max {near['inv_max']:.2f}")
    return text + " (all in 1/1000 of the diagonal)."


# ============================================================== polygonize
def polygonize_section(page: Page, plan: Plan, fitted: dict[str, Path]) -> None:
    from bench import polygonize as poly_bench

    from slim_addon.core.mesh.field import SlimField
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.mesh.polygonize import polygonize

    have_mc = _imports("skimage", "dense marching cubes")
    page.add("## Polygonization: distance against time", "",
             "Sparse marching tetrahedra with vertices projected onto the zero set (`slim_addon/core/mesh/polygonize.py`) against "
             "dense marching cubes (scikit-image) on a full grid of the same field, at the same spacing "
             "h = diagonal / divisions. *Zero set*: the largest distance |f| / |grad f| of the face centroids to "
             "the SLIM surface (how far the flat triangles stray; vertices of the sparse mesh sit within ~1e-12), "
             "relative to the diagonal. *Truth*: the largest distance of the vertices to the analytic surface "
             "(samples only). CPU seconds are process time.", "",
             f"Device: {page.cpu}. Measured {page.stamp}.", "")
    cases = dict(poly_bench.models())
    for short, path in fitted.items():
        cases[f"{short} fit"] = (lambda path=path: load_model(path), None)
    rows_out, series = [], []
    for ci, (name, (build, truth)) in enumerate(cases.items()):
        model = build()
        field = SlimField(model)
        lo, hi = field.bounds()
        diag = float(np.linalg.norm(hi - lo))
        sparse_pts, dense_pts = [], []
        for div in plan.poly_divisions:
            h = diag / div
            c0 = time.process_time()
            mesh = polygonize(field, h)
            seconds = time.process_time() - c0
            m = _mesh_measures(poly_bench, field, truth, mesh.vertices, mesh.faces, diag)
            rows_out.append({"model": name, "divisions": div, "method": "sparse", "cpu": seconds,
                             "points": mesh.stats["lattice_points"], **m})
            sparse_pts.append((seconds, m["zero_c"]))
            if have_mc:
                v, f, dense_s, points = poly_bench.dense_marching_cubes(field, h)
                m = _mesh_measures(poly_bench, field, truth, v, f, diag)
                rows_out.append({"model": name, "divisions": div, "method": "dense MC", "cpu": dense_s,
                                 "points": points, **m})
                dense_pts.append((dense_s, m["zero_c"]))
            _progress(f"polygonize {name} {div}: sparse {seconds:.1f} s")
        color = svgplot.COLORS[ci % len(svgplot.COLORS)]
        labels = [f"{d}" for d in plan.poly_divisions]
        series.append(Series(f"{name} sparse", sparse_pts, color, "solid", "circle", labels))
        if dense_pts:
            series.append(Series(f"{name} dense MC", dense_pts, color, "dashed", "square"))
    page.results["polygonize"] = rows_out
    finest = max(plan.poly_divisions)
    for name in cases:
        pair = {r["method"]: r for r in rows_out if r["model"] == name and r["divisions"] == finest}
        if "sparse" in pair and "dense MC" in pair:
            sp, mc = pair["sparse"], pair["dense MC"]
            page.add(f"*{name}, {finest} divisions:* sparse {sp['cpu']:.2f} s, centroids within "
                     f"{sp['zero_c']:.1e}, vertices within {sp['zero_v']:.0e}, {sp['points']:,} lattice points; "
                     f"dense MC {mc['cpu']:.2f} s, centroids {mc['zero_c']:.1e}, vertices {mc['zero_v']:.1e}, "
                     f"{mc['points']:,} points ({mc['points'] / sp['points']:.1f}x).", "")
    pairs = [({r["method"]: r for r in rows_out if r["model"] == name and r["divisions"] == finest}) for name in cases]
    pairs = [p for p in pairs if "sparse" in p and "dense MC" in p]
    if pairs:
        ratio = [p["dense MC"]["points"] / p["sparse"]["points"] for p in pairs]
        slow = [p["sparse"]["cpu"] / p["dense MC"]["cpu"] for p in pairs]
        page.readme += [f"**Polygonization** ({finest} lattice cells across the diagonal, {len(pairs)} models): the "
                        f"sparse polygonizer's vertices lie within "
                        f"{max(p['sparse']['zero_v'] for p in pairs):.0e} of the diagonal from the zero set (worst "
                        f"model), its face centroids within {max(p['sparse']['zero_c'] for p in pairs):.1e}; it "
                        f"evaluates {min(ratio):.1f}-{max(ratio):.1f}x fewer lattice points than dense marching "
                        f"cubes on the same field (centroids within "
                        f"{max(p['dense MC']['zero_c'] for p in pairs):.1e} at worst), in "
                        f"{min(slow):.1f}-{max(slow):.1f}x its CPU time.", ""]
    page.add(*table(["model", "divisions", "method", "CPU s", "lattice points", "faces", "watertight",
                     "zero set, centroids", "zero set, vertices", "truth, vertices"],
                    [[r["model"], str(r["divisions"]), r["method"], fmt(r["cpu"]), f"{r['points']:,}",
                      f"{r['faces']:,}", "yes" if r["watertight"] else "no", fmt(r["zero_c"], ".1e"),
                      fmt(r["zero_v"], ".1e"), fmt(r.get("true_v"), ".1e")] for r in rows_out]))
    page.plot("polygonize_error_vs_time", series, title="Polygonization: distance to the zero set against time",
              caption=page.caption(page.cpu, "bench/report.py polygonize"),
              xlabel="CPU seconds", ylabel="max centroid distance / diagonal")


def _mesh_measures(poly_bench, field, truth, vertices, faces, diag) -> dict:
    from slim_addon.core.mesh.polygonize import mesh_topology, zero_set_distance

    topo = mesh_topology(faces, len(vertices))
    out = {"faces": int(len(faces)), "watertight": bool(topo["watertight"]),
           "zero_v": float(np.nanmax(zero_set_distance(field, vertices))) / diag,
           "zero_c": float(np.nanmax(zero_set_distance(field, vertices[faces].mean(axis=1)))) / diag}
    if truth is not None:
        out["true_v"] = float(truth.distance(vertices).max()) / diag
    return out


# ================================================================== render
def render_section(page: Page, plan: Plan, fitted: dict[str, Path], gpu_device: str) -> None:
    from bench import render as render_bench

    from slim_addon.core.render import raycast
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.blender.gpu_renderer import SlimGpuRenderer

    page.add("## GPU passes: frame time and error against the float64 reference", "",
             "Per model and resolution: the three passes plus a read-back (median of "
             f"{plan.repeats} frames after two warm-up frames), the float64 CPU reference ray caster "
             "(`slim_addon/core/render/raycast.py`) on the same camera (one frame), and the *raster limit*: the same instanced "
             "quads, targets, blend and depth states (its pass 2 tested against the real pass 1's depth) with a trivial "
             "fragment shader. Error of the GPU buffers against "
             "the reference: silhouette IoU, depth error relative to the model's bounding diagonal (99.5th "
             "percentile and max over pixels both cover), normal angle (99th percentile and max), the blend's weight sum "
             "(relative where above 1; 99.5th percentile and max over pixels either side touches), NaN/Inf count. "
             "Wall milliseconds; the machine may be shared (load average below).", "",
             f"Device: {gpu_device}; CPU reference on {page.cpu}. Measured {page.stamp}; {machine.load_text()}.",
             "")
    cases = [(f"rippled torus {n // 1000}K", lambda n=n: render_bench.synthetic_model(n)) for n in plan.render_leaves]
    cases.append(("torus sample", lambda: load_model(REPO / "sample_models" / "torus.slim")))
    cases += [(f"{short} fit {plan.keep_tolerance:g}", lambda p=p: load_model(p)) for short, p in fitted.items()]
    renderer = SlimGpuRenderer()
    rows = []
    for name, build in cases:
        model = build()
        lo, hi = model.bounds(leaves_only=True)
        diag = float(np.linalg.norm(hi - lo))
        gm = renderer.model(("bench", name), 0, model)
        for size in plan.render_sizes:
            cam = render_bench.frame_camera(model, size)
            slim = render_bench.time_frames(renderer, gm, cam, plan.repeats)
            stats = renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), size, size)
            got = renderer.read_buffers()
            raster = render_bench.time_frames(renderer, gm, cam, plan.repeats, raster_only=True)
            t0 = time.perf_counter()
            ref = raycast.render(model, cam)
            cpu_ms = (time.perf_counter() - t0) * 1e3
            err = image_error(got, ref, diag)
            rows.append({"model": name, "nodes": model.node_count, "drawn": int(stats["drawn_nodes"]), "size": size,
                         "gpu_ms": slim["ms"], "gpu_cpu_ms": slim["cpu_ms"], "ms_per_pass": slim["ms_per_pass"],
                         "raster_ms": raster["ms"], "cpu_reference_ms": cpu_ms, **err})
            _progress(f"render {name} {size}: GPU {slim['ms']:.0f} ms, reference {cpu_ms:.0f} ms, "
                      f"IoU {err['iou']:.4f}")
        renderer.release(("bench", name))
    renderer.free()
    page.results["render"] = {"device": gpu_device, "rows": rows}
    page.add(*table(["model", "nodes (drawn)", "size", "GPU ms", "pass 1 / 2 / 3 ms", "raster limit ms",
                     "GPU / raster", "CPU reference ms", "reference / GPU", "IoU", "depth p99.5 / max",
                     "normal p99 / max deg", "weight p99.5 / max", "NaN"],
                    [[r["model"], f"{r['nodes']:,} ({r['drawn']:,})", f"{r['size']}²", fmt(r["gpu_ms"], ".1f"),
                      " / ".join(fmt(r["ms_per_pass"][k], ".1f") for k in ("pass1", "pass2", "pass3")),
                      fmt(r["raster_ms"], ".1f"), fmt(r["gpu_ms"] / r["raster_ms"]), fmt(r["cpu_reference_ms"], ".0f"),
                      fmt(r["cpu_reference_ms"] / r["gpu_ms"], ".1f") + "x", fmt(r["iou"], ".4f"),
                      f"{fmt(r['depth_p995'], '.1e')} / {fmt(r['depth_max'], '.1e')}",
                      f"{fmt(r['normal_p99'], '.3f')} / {fmt(r['normal_max'], '.2f')}",
                      f"{fmt(r['weight_p995'], '.1e')} / {fmt(r['weight_max'], '.1e')}", str(r["nan"])]
                     for r in rows]))
    text = render_summary(rows, plan)
    page.add("", text)
    at = [r for r in rows if r["size"] == 512]
    if at:
        page.readme += [f"**GPU passes** against the float64 reference ray caster, 512x512, median of {plan.repeats} "
                        f"frames ({gpu_device}):", "",
                        *table(["model", "nodes drawn", "GPU", "raster limit", "CPU reference"],
                               [[r["model"], f"{r['drawn']:,}", fmt(r["gpu_ms"], ".0f") + " ms",
                                 fmt(r["raster_ms"], ".0f") + " ms", fmt(r["cpu_reference_ms"], ".0f") + " ms"]
                                for r in at]), "", text, ""]
    page.add("", "Kanai et al. 2006 (GeForce 7900 GTX, 512x512): 5-25K-node models at 21-45 fps (22-48 ms), "
             "the 185K-leaf xyzrgb dragon at 78 ms; 3-7x faster than their CPU renderer.")
    series = []
    for i, size in enumerate(plan.render_sizes):
        pick = sorted((r for r in rows if r["size"] == size), key=lambda r: r["drawn"])
        color = svgplot.COLORS[i % len(svgplot.COLORS)]
        series.append(Series(f"GPU {size}²", [(r["drawn"], r["gpu_ms"]) for r in pick], color, "solid", "circle"))
        series.append(Series(f"raster limit {size}²", [(r["drawn"], r["raster_ms"]) for r in pick], color,
                             "dotted", "none"))
        series.append(Series(f"CPU reference {size}²", [(r["drawn"], r["cpu_reference_ms"]) for r in pick], color,
                             "dashed", "square"))
    page.plot("render_time_vs_nodes", series, title="Frame time against drawn nodes",
              caption=page.caption(gpu_device, "bench/report.py render"),
              xlabel="nodes drawn", ylabel="ms per frame")
    err_series = [Series(f"depth p99.5, {size}²", [(r["gpu_ms"], max(r["depth_p995"], 1e-9)) for r in
                                                   sorted((r for r in rows if r["size"] == size),
                                                          key=lambda r: r["gpu_ms"])],
                         svgplot.COLORS[i % len(svgplot.COLORS)], "solid", "circle",
                         [r["model"].replace("rippled torus ", "") for r in
                          sorted((r for r in rows if r["size"] == size), key=lambda r: r["gpu_ms"])])
                  for i, size in enumerate(plan.render_sizes)]
    page.plot("render_error_vs_time", err_series, title="GPU depth error against the reference, against frame time",
              caption=page.caption(gpu_device, "bench/report.py render"),
              xlabel="GPU ms per frame", ylabel="depth error / diagonal (p99.5)")


def render_summary(rows: list[dict], plan: Plan) -> str:
    """Percentiles and maxima over all frames, the worst frame of each named."""
    def worst(key):
        r = max(rows, key=lambda r: r[key])
        return f"{r[key]:{'.3f' if 'normal' in key else '.1e'}} ({r['model']}, {r['size']}²)"

    text = (f"Over all {len(rows)} frames: IoU >= {min(r['iou'] for r in rows):.4f}; depth error p99.5 <= "
            f"{worst('depth_p995')}, max {worst('depth_max')} of the diagonal; normals p99 <= "
            f"{worst('normal_p99')}, max {worst('normal_max')} degrees; weight sum p99.5 <= {worst('weight_p995')}, "
            f"max {worst('weight_max')}; {sum(r['nan'] for r in rows)} NaN/Inf.")
    size = 512 if any(r["size"] == 512 for r in rows) else max(plan.render_sizes)
    at = [r for r in rows if r["size"] == size]
    return (text + f" At {size}², reference / GPU: "
            + ", ".join(f"{r['model']} {r['cpu_reference_ms'] / r['gpu_ms']:.1f}x" for r in at)
            + "; GPU / raster limit: " + ", ".join(f"{r['gpu_ms'] / r['raster_ms']:.2f}" for r in at) + ".")


def image_error(got: dict, ref: dict, diag: float) -> dict:
    """GPU buffers against the reference's: IoU, relative depth and normal errors, garbage."""
    from slim_verify.stability import angle_deg, buffer_garbage

    both = got["mask"] & ref["mask"]
    union = got["mask"] | ref["mask"]
    depth = np.abs(got["depth"][both].astype(np.float64) - ref["depth"][both]) / diag
    angle = angle_deg(got["normal"][both], ref["normal"][both])
    have = bool(both.any())
    # The blend's weight sum W, wherever either side has one (as tests/test_gpu_cases.py): relative where W > 1.
    seen = union | (got["weight"] > 0) | (ref["weight"] > 0)
    w_ref = ref["weight"][seen].astype(np.float64)
    weight = np.abs(got["weight"][seen].astype(np.float64) - w_ref) / np.maximum(w_ref, 1.0)
    return {"iou": float(both.sum() / max(union.sum(), 1)),
            "weight_p995": float(np.percentile(weight, 99.5)) if seen.any() else math.nan,
            "weight_max": float(weight.max()) if seen.any() else math.nan,
            "depth_p995": float(np.percentile(depth, 99.5)) if have else math.nan,
            "depth_max": float(depth.max()) if have else math.nan,
            "normal_p99": float(np.percentile(angle, 99)) if have else math.nan,
            "normal_max": float(angle.max()) if have else math.nan,
            "nan": buffer_garbage(got)}


# ==================================================================== main
def _imports(module: str, what: str) -> bool:
    try:
        __import__(module)
        return True
    except Exception as exc:  # ImportError, or a missing system library
        print(f"{what} skipped: {module} does not import ({exc}); `make bench` installs it", file=sys.stderr)
        return False


def _progress(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a reduced set, for checking the machinery")
    ap.add_argument("--out", help="the page to write (default docs/benchmarks.md; out/bench/benchmarks.md with --quick)")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, from {SECTIONS}")
    args = ap.parse_args(argv)
    sections = [s for s in args.sections.split(",") if s]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        ap.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")
    plan = QUICK if args.quick else Plan()
    out = Path(args.out) if args.out else (REPO / "out" / "bench" / "benchmarks.md" if args.quick
                                           else REPO / "docs" / "benchmarks.md")
    page = Page(out.resolve())
    models_dir = REPO / "out" / "bench" / "models"
    models_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    page.add("# Benchmarks: error against run time", "",
             f"Written by `{'bench/report.py --quick' if args.quick else 'make bench'}` on {page.stamp}. "
             f"Machine: {page.cpu}. Sections: {', '.join(sections)}. Each section is a generated block stamped "
             "with its own run: `make bench SECTIONS=a,b` measures those again and rewrites only their blocks, "
             "so the figures of one section always come from one run.", "",
             "Scans are read from `../shared/scans` (never redistributed); synthetic models come from "
             "`slim_verify/synthetic.py`, samples from `sample_models/`. Raw figures: "
             f"[{page.plot_dir.name}/results.json]({page.plot_dir.name}/results.json).", "")
    fitted: dict[str, Path] = {}
    if "fit" in sections:
        with page.section("fit"):
            fitted = fit_section(page, plan, models_dir)
    else:  # reuse an earlier run's fits when they are there
        fitted = {s: models_dir / f"{s}_fit.slim" for s in plan.scans if (models_dir / f"{s}_fit.slim").exists()}
    if "polygonize" in sections:
        with page.section("polygonize"):
            polygonize_section(page, plan, {k: v for k, v in fitted.items() if k == "bunny"})
    plugins = {name: importlib.import_module(f"bench.section_{name}") for name in PLUGIN_SECTIONS if name in sections}
    gpu_device = None
    if "render" in sections or any(m.NEEDS_GPU for m in plugins.values()):
        import bpy  # noqa: F401  (the gpu module needs it)

        from slim_addon.blender.gpu_context import ensure_gpu_context

        ensure_gpu_context()
        gpu_device = machine.gpu_text()
    if "render" in sections:
        with page.section("render"):
            render_section(page, plan, fitted, gpu_device)
    for name, module in plugins.items():
        _progress(f"section {name}")
        with page.section(name):
            module.run(page, plan, fitted, gpu_device)
    whole = set(sections) == set(SECTIONS)
    page.add("", f"Whole run: {time.perf_counter() - t_start:.0f} s wall.")
    page.write(whole=whole)
    print(f"wrote {page.path} and {page.plot_dir}/", flush=True)
    if not args.quick and args.out is None:
        write_readme(REPO / "README.md", page, whole)
    return 0


if __name__ == "__main__":
    sys.exit(main())
