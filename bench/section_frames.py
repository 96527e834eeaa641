"""The viewport's frame loop (bench/report.py section "frames").

What the 3D view's draw handler does per frame (slim_addon/blender/viewport.py:
an LOD cut per object, the passes on each object's screen rectangle into
its (view, object) slot, the composite into a framebuffer with a depth
buffer) for three objects, timed per frame until the GPU is done:

- a 60-frame orbit around them (every frame new: all passes run),
- a zoom out,
- idle redraws (nothing changed: composites only, the frame cache),
- two views of different sizes drawn in turn (each keeps its frames),

each next to the raster limit of the same frames (the trivial fragment
shaders, bench/render.py), with the viewport's occlusion culling
(viewport.SCENE_DEPTH_REJECTION; nothing hides these objects, so the loop
carries its cost and none of its gain). Then the cost of screen area:
eight objects covering about 1/16 of a 1024x768 region each against one
covering half of it, with and without the per-object rectangles; and of
occlusion: the one object in front of nothing, entirely behind a wall and
half behind one, with and without the culling (every frame reads the
depth and tests the nodes again, as when the scene changes).

    .venv/bin/python -m bench.report --quick --sections frames --out /tmp/b4/benchmarks.md
"""

from __future__ import annotations

import math
import time

import numpy as np

from slim_verify.blender_runner import REPO

NEEDS_GPU = True
SAMPLES = REPO / "sample_models"


def _place(model, position, size: float) -> np.ndarray:
    """Model matrix: the model's bounding sphere to radius `size` at `position`."""
    center, radius = model.bounding_sphere()
    m = np.eye(4)
    m[:3, :3] *= size / radius
    m[:3, 3] = np.asarray(position, dtype=np.float64) - (size / radius) * np.asarray(center)
    return m


class _Loop:
    """Objects, their cutters and a framebuffer per view size."""

    def __init__(self, models: list, placements: list) -> None:
        from slim_addon.blender import viewport
        from slim_addon.blender.gpu_context import ensure_gpu_context
        from slim_addon.blender.gpu_renderer import SlimGpuRenderer
        from slim_addon.blender.viewport_occlusion import OcclusionCulling
        from slim_addon.core.lod.cut import LodCutter

        ensure_gpu_context()
        self.renderer = SlimGpuRenderer()
        self.occlusion = OcclusionCulling()
        self.viewport_occlusion = viewport.SCENE_DEPTH_REJECTION
        self.objects = []
        for i, (model, matrix) in enumerate(zip(models, placements)):
            gm = self.renderer.model(f"m{i}", 0, model)
            self.objects.append((i, gm, LodCutter(model), matrix, model))
        self.framebuffers: dict = {}

    def framebuffer(self, width: int, height: int):
        import gpu

        fb = self.framebuffers.get((width, height))
        if fb is None:
            color = gpu.types.GPUTexture((width, height), format="RGBA16F")
            depth = gpu.types.GPUTexture((width, height), format="DEPTH_COMPONENT32F")
            fb = self.framebuffers[(width, height)] = (gpu.types.GPUFrameBuffer(color_slots=(color,),
                                                                                depth_slot=depth), color, depth)
        return fb[0]

    def frame(self, view: np.ndarray, proj: np.ndarray, width: int, height: int, view_key="a",
              raster_only: bool = False, crop: bool = True, reuse: bool = True, wall: float = 1.0,
              scene: bool = False, occlusion: bool | None = None, half_wall: float | None = None,
              ) -> tuple[float, int, float]:
        """One frame of every object; (ms until the GPU is done, objects
        served from the cache, CPU ms of the whole process: llvmpipe draws
        on this process's threads, so this one holds against other load on
        a shared machine). raster_only: the raster limit, the sum of
        the timed trivial passes (the real pass 1 it is depth-tested
        against runs untimed). wall: the scene's window depth (1: nothing);
        half_wall: that depth over the region's left half only, the right
        half at `wall`. occlusion: the viewport's node culling against that
        depth (viewport_occlusion.py; default as the viewport has it), its
        result kept while view, cut and wall stay the same when `reuse`;
        scene: pass 1's per-fragment rejection against the depth as well."""
        import gpu

        from slim_addon.blender.viewport_occlusion import Request
        from slim_addon.core.lod.cut import LodSettings, ViewSpec

        occlusion = self.viewport_occlusion if occlusion is None else occlusion
        fb = self.framebuffer(width, height)
        cached, raster_ms, raster_cpu = 0, 0.0, 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        with fb.bind():
            fb.clear(color=(0.2, 0.2, 0.2, 1.0), depth=wall)
            if half_wall is not None:
                gpu.state.scissor_test_set(True)
                gpu.state.scissor_set(0, 0, width // 2, height)
                fb.clear(color=(0.4, 0.4, 0.4, 1.0), depth=half_wall)
                gpu.state.scissor_test_set(False)
            gpu.state.viewport_set(0, 0, width, height)
            depth = [None]

            def scene_depth():  # per-fragment rejection: read once per frame, on the first miss
                if depth[0] is None:
                    buf = fb.read_depth(0, 0, width, height)
                    buf.dimensions = width * height
                    depth[0] = gpu.types.GPUTexture((width, height), format="R32F", data=buf)
                return depth[0]

            jobs = []
            for i, gm, cutter, matrix, model in self.objects:
                model_view = view @ matrix
                cut = cutter.cut(ViewSpec(model_view, proj, width, height, proj[3, 3] == 0.0), LodSettings())
                jobs.append((i, gm, model_view, cut.node_ids, model))
            if occlusion and not raster_only:
                requests = [Request((view_key, i), model.centers, model.radii, ids, model_view, proj, width, height,
                                    proj[3, 3] == 0.0, (wall, half_wall) if reuse else None)
                            for i, _, model_view, ids, model in jobs]
                self.occlusion.cull(requests)
                jobs = [job[:3] + (req.ids,) for job, req in zip(jobs, requests)]
            for i, gm, model_view, ids, *_ in jobs:
                if len(ids) == 0:
                    continue  # hidden: no pass
                slot = (view_key, i) if reuse else None
                stats = self.renderer.render(gm, model_view, proj, width, height, node_ids=ids, slot=slot,
                                             crop=crop, raster_only=raster_only, timing=raster_only,
                                             scene_depth=scene_depth if scene else None,
                                             scene_key=(wall, half_wall))
                cached += bool(stats["cached"])
                raster_ms += sum(stats["ms_per_pass"].values())
                raster_cpu += sum(stats["cpu_ms_per_pass"].values())
                self.renderer.composite_to_viewport(slot)
            fb.read_color(0, 0, 1, 1, 4, 0, "FLOAT")  # waits for the GPU
        if raster_only:
            return raster_ms, cached, raster_cpu
        return (time.perf_counter() - t0) * 1e3, cached, (time.process_time() - c0) * 1e3

    def free(self) -> None:
        self.renderer.free()
        self.occlusion.free()
        self.framebuffers.clear()


def _orbit_camera(angle: float, distance: float, width: int, height: int):
    from slim_addon.core.render.camera import Camera

    direction = (math.sin(angle), 0.35, math.cos(angle))
    cam = Camera.framing((0.0, 0.0, 0.0), 2.6 * distance, width, height, direction=direction)
    return cam.view_matrix(), cam.projection_matrix()


def _scene_models(fitted: dict):
    from slim_addon.core.formats.model_io import load_model

    names = ["torus", "sphere", "bunny" if "bunny" in fitted else "ellipsoid"]
    paths = [SAMPLES / "torus.slim", SAMPLES / "sphere.slim", fitted.get("bunny", SAMPLES / "ellipsoid.slim")]
    return names, [load_model(str(p)) for p in paths]


def _loop_phases(plan, fitted) -> dict:
    names, models = _scene_models(fitted)
    placements = [_place(m, pos, 0.8) for m, pos in zip(models, ((-1.7, 0, 0), (0, 0, 0), (1.7, 0, 0)))]
    loop = _Loop(models, placements)
    w, h = (320, 240) if plan.quick else (640, 480)
    w2, h2 = (240, 200) if plan.quick else (480, 400)
    n_orbit = 12 if plan.quick else 60
    n_other = 6 if plan.quick else 20
    try:
        loop.frame(*_orbit_camera(0.0, 1.0, w, h), w, h, "warm")  # shaders compile outside the timings
        loop.frame(*_orbit_camera(0.0, 1.0, w, h), w, h, "warm", raster_only=True)
        phases = {}
        orbit = [_orbit_camera(2 * math.pi * k / n_orbit, 1.0, w, h) for k in range(n_orbit)]
        phases["orbit"] = [loop.frame(v, p, w, h) for v, p in orbit]
        phases["orbit raster limit"] = [loop.frame(v, p, w, h, "raster", raster_only=True) for v, p in orbit]
        zoom = [_orbit_camera(0.3, 1.0 + 3.0 * k / n_other, w, h) for k in range(n_other)]
        phases["zoom out"] = [loop.frame(v, p, w, h) for v, p in zoom]
        phases["zoom out raster limit"] = [loop.frame(v, p, w, h, "raster", raster_only=True) for v, p in zoom]
        still = _orbit_camera(0.3, 1.0, w, h)
        phases["idle"] = [loop.frame(*still, w, h) for _ in range(n_other)]
        still2 = _orbit_camera(0.3, 1.0, w2, h2)
        two = []
        for k in range(n_other):
            two.append(loop.frame(*still, w, h, "a") if k % 2 == 0 else loop.frame(*still2, w2, h2, "b"))
        phases["two views"] = two
        phases["two views, full frames"] = [loop.frame(*(still if k % 2 == 0 else still2),
                                                       *((w, h) if k % 2 == 0 else (w2, h2)), reuse=False)
                                            for k in range(n_other)]
    finally:
        loop.free()
    return {"objects": names, "size": [w, h], "second_view": [w2, h2], "phases": phases}


# The rows of _occlusion_costs: (name, _Loop.frame's arguments; "wall": the wall's depth).
OCCLUSION_ROWS = (
    ("visible", {"occlusion": False}),
    ("visible, occlusion culling", {"occlusion": True}),
    ("behind a wall", {"wall": "wall", "occlusion": False}),
    ("behind a wall, occlusion culling", {"wall": "wall", "occlusion": True}),
    ("behind a wall, per-fragment rejection only", {"wall": "wall", "occlusion": False, "scene": True}),
    ("half behind a wall", {"half_wall": "wall", "occlusion": False}),
    ("half behind a wall, occlusion culling", {"half_wall": "wall", "occlusion": True}),
    ("half behind a wall, occlusion culling and per-fragment rejection",
     {"half_wall": "wall", "occlusion": True, "scene": True}),
)


def _area_costs(plan) -> dict:
    """Eight objects of 1/16 of the region each against one of half of it."""
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.render.camera import Camera

    w, h = (512, 384) if plan.quick else (1024, 768)
    sphere = load_model(str(SAMPLES / "sphere.slim"))
    cam = Camera("orthographic", (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 35.0, 2.0, near=1.0,
                 far=20.0, width=w, height=h)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    aspect = w / h
    # A disc of radius r covers pi r^2 of the 2 aspect x 2 region: half of it
    # at r = sqrt(2 aspect / pi), 1/16 at r = sqrt(aspect / (4 pi)).
    big = [_place(sphere, (0, 0, 0), math.sqrt(2 * aspect / math.pi))]
    r = math.sqrt(aspect / (4 * math.pi))
    small = [_place(sphere, (x * aspect * 0.5, y * 0.5, 0), r) for x in (-1.5, -0.5, 0.5, 1.5) for y in (-1, 1)]
    out = {"size": [w, h]}
    repeats = 3 if plan.quick else 7
    for name, placements in (("one object, half the region", big), ("eight objects, 1/16 each", small)):
        loop = _Loop([sphere] * len(placements), placements)
        try:
            for crop in (True, False):
                loop.frame(view, proj, w, h, crop=crop, reuse=False)
                ms = [loop.frame(view, proj, w, h, crop=crop, reuse=False)[2] for _ in range(repeats)]
                out[f"{name}, {'rectangles' if crop else 'full-region passes'}"] = float(np.median(ms))
        finally:
            loop.free()
    return out


def _occlusion_costs(plan) -> dict:
    """The torus sample over about half of the region (orthographic, as
    _area_costs), in front of nothing, entirely behind a wall (a scene depth
    between it and the eye) and half behind one, with and without the
    viewport's occlusion culling and pass 1's per-fragment rejection; every
    frame runs the culling and the passes afresh."""
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.render.camera import Camera

    w, h = (512, 384) if plan.quick else (1024, 768)
    torus = load_model(str(SAMPLES / "torus.slim"))
    cam = Camera("orthographic", (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 35.0, 2.0, near=1.0,
                 far=20.0, width=w, height=h)
    view, proj = cam.view_matrix(), cam.projection_matrix()
    out = {"size": [w, h], "model": "torus", "nodes": torus.node_count}
    repeats = 3 if plan.quick else 7
    loop = _Loop([torus], [_place(torus, (0, 0, 0), math.sqrt(2 * (w / h) / math.pi))])
    try:
        clip = proj @ view @ np.array([0.0, 0.0, 5.0, 1.0])  # a plane between the eye and the torus
        wall = float(0.5 * clip[2] / clip[3] + 0.5)
        rows = [(name, {k: (wall if v == "wall" else v) for k, v in kw.items()}) for name, kw in OCCLUSION_ROWS]
        times: dict = {name: [] for name, _ in rows}
        for repeat in range(repeats + 1):  # the rows in turn, so that other load on the machine hits them alike
            for name, kw in rows:
                cpu = loop.frame(view, proj, w, h, reuse=False, **kw)[2]
                if repeat:  # the first round compiles and warms up
                    times[name].append(cpu)
                if name == "visible, occlusion culling":
                    out["read-back pixels"] = loop.occlusion.pixels_read
                    out["read-back ms"] = loop.occlusion.read_ms
        out.update({name: float(np.median(v)) for name, v in times.items()})
    finally:
        loop.free()
    return out


def run(page, plan, fitted, gpu_device) -> None:
    from bench.report import fmt, table
    from bench.svgplot import Series

    loop = _loop_phases(plan, fitted)
    area = _area_costs(plan)
    occ = _occlusion_costs(plan)
    page.results["frames"] = {"device": gpu_device, "loop": loop, "area": area, "occlusion": occ}
    phases = loop["phases"]
    from slim_addon.blender import viewport

    culling = ("occlusion culling as in the viewport (nothing hides these objects)" if viewport.SCENE_DEPTH_REJECTION
               else "no occlusion culling (off in the viewport)")
    med = {k: float(np.median([ms for ms, _, _ in v])) for k, v in phases.items()}
    cpu = {k: float(np.median([c for _, _, c in v])) for k, v in phases.items()}
    w, h = loop["size"]
    page.add("", "## Viewport frames", "",
             f"The 3D view's draw loop (bench/section_frames.py): {', '.join(loop['objects'])} side by side, "
             f"{w}x{h} (second view {loop['second_view'][0]}x{loop['second_view'][1]}), an LOD cut per object "
             f"at the default threshold, {culling}, "
             f"the passes on each object's screen rectangle, composited with depth; "
             f"ms per frame until the GPU is done. Device: {gpu_device}. Timings on a shared machine.", "")
    rows = []
    for name in ("orbit", "zoom out", "idle", "two views", "two views, full frames"):
        frames = phases[name]
        limit = med.get(f"{name} raster limit")
        rows.append([name, str(len(frames)), fmt(med[name]), fmt(limit), fmt(cpu[name]),
                     fmt(cpu.get(f"{name} raster limit")), str(sum(c for _, c, _ in frames)) + f" of {3 * len(frames)}"])
    page.add(*table(["phase", "frames", "median ms per frame", "raster limit ms", "CPU ms per frame",
                     "raster limit CPU ms", "objects from the cache"], rows))
    page.add("", f"By CPU time, an idle redraw costs {fmt(cpu['idle'] / cpu['orbit'], '.3f')} of an orbit frame; "
                 f"two views drawn in turn cost {fmt(cpu['two views'] / cpu['two views, full frames'], '.3f')} of "
                 f"their full frames.", "")
    aw, ah = area["size"]
    rows = [[k, fmt(v)] for k, v in area.items() if k != "size"]
    page.add(f"Screen area ({aw}x{ah}, the sphere sample, orthographic, all passes every frame; median CPU "
             f"ms of the process per frame):", "", *table(["objects", "CPU ms per frame"], rows), "")
    ratio = area["eight objects, 1/16 each, rectangles"] / area["one object, half the region, rectangles"]
    page.add(f"Eight objects of 1/16 each cost {fmt(ratio)}x one of half the region with per-object "
             f"rectangles.", "")
    ow, oh = occ["size"]
    page.add(f"Occlusion ({ow}x{oh}, the {occ['model']} sample, {occ['nodes']:,} nodes, over about half the "
             f"region, orthographic; a wall is a scene depth between it and the eye; the culling and all "
             f"passes every frame; median CPU ms of the process per frame):", "",
             *table(["frame", "CPU ms per frame"], [[name, fmt(occ[name])] for name, _ in OCCLUSION_ROWS]), "")
    hidden = occ["behind a wall, occlusion culling"] / occ["visible"]
    fragment = occ["behind a wall, per-fragment rejection only"] / occ["visible"]
    overhead = occ["visible, occlusion culling"] / occ["visible"]
    half = occ["half behind a wall, occlusion culling"] / occ["half behind a wall"]
    both = (occ["half behind a wall, occlusion culling and per-fragment rejection"]
            / occ["half behind a wall, occlusion culling"])
    page.add(f"Entirely behind the wall, with the viewport's occlusion culling, the object costs "
             f"{fmt(hidden, '.3f')} of its visible frame (pass 1's per-fragment rejection alone: "
             f"{fmt(fragment)}). Half behind it, the culling costs {fmt(half)} of the frame without it, "
             f"and adding the per-fragment rejection {fmt(both)} of the culling alone. In front of nothing "
             f"the culling costs {fmt(overhead, '.3f')}x the frame without it (the depth read-back and the "
             f"node test; the read-back of {occ['read-back pixels']:,} pixels and its pyramid took "
             f"{fmt(occ['read-back ms'])} ms).", "")
    series = []
    for name, color, line in (("orbit", "#1f77b4", "solid"), ("orbit raster limit", "#1f77b4", "dashed"),
                              ("zoom out", "#2ca02c", "solid"), ("zoom out raster limit", "#2ca02c", "dashed"),
                              ("idle", "#d62728", "solid"), ("two views", "#9467bd", "solid")):
        start = {"orbit": 0, "orbit raster limit": 0}.get(name)
        if start is None:
            start = len(phases["orbit"]) + (0 if name.startswith("zoom") else
                                            len(phases["zoom out"]) + (0 if name == "idle" else len(phases["idle"])))
        series.append(Series(name, [(start + k + 1, ms) for k, (ms, _, _) in enumerate(phases[name])], color=color,
                             line=line, marker="none" if "limit" in name else "circle"))
    page.plot("frames_loop", series, title="Viewport frame loop", caption=page.caption(gpu_device,
                                                                                       "bench/section_frames.py"),
              xlabel="frame", ylabel="ms per frame", logx=False, logy=True)
