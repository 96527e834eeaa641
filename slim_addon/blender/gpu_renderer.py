"""The GPU billboard passes of docs/RENDERING.md in Blender's `gpu` module.

Viewport / offscreen API (details in docs/GPU.md):

    renderer = SlimGpuRenderer()
    gm = renderer.model(owner, version, model_or_factory)
        # Uploads the node texture only when `version` changes for `owner`
        # (e.g. owner = mesh.session_uid, version = the data version); a
        # factory (zero-argument callable) is only called on a cache miss.
    renderer.prepare(gm, options)        # optional: compile the variants ahead
    stats = renderer.render(gm, view_matrix, projection_matrix, width, height,
                            options=None, node_ids=None, timing=False,
                            slot=None, crop=False)
        # view_matrix: model -> view (viewport: region_data.view_matrix @
        # object.matrix_world, non-uniform scale allowed); projection: an
        # OpenGL perspective/orthographic matrix (region_data.window_matrix),
        # 0 < near. node_ids: the drawn nodes (default the leaves; indices or
        # a boolean mask, e.g. an LOD cut); a new set replaces a small index
        # texture, never the node texture. slot: the caller's key of this
        # frame (viewport: (region, object)): an unchanged frame in the same
        # slot runs no pass (stats["cached"]). crop: the passes run on the
        # model's screen rectangle only (stats["rect"]), same pixels.
    renderer.composite_to_viewport(slot=None)
        # Draws the slot's (default: the last render's) shaded colour into the
        # bound framebuffer (viewport width x height) with gl_FragDepth of the
        # SLIM hit under the same matrices (depth test LESS_EQUAL, depth
        # writes on), so scene objects and the surface occlude each other.
    buffers = renderer.read_buffers(slot=None)  # mask, depth, position, normal, color, weight
    renderer.release(owner); renderer.release_slots(predicate); renderer.free()

Targets (gpu_targets.py): passes 1 and 2 write scratch targets shared per
region size, pass 3 writes the slot's own textures the size of its
rectangle. Passes: (1) nearest accepted hit with Z correction (t-hat into
an R32F target), (2) ADDITIVE_PREMULT blend of (w n, w) and w t into an
RGBA32F and an R32F target at once (t: distance from the pixel's ray start
o, where the model's depth range begins, so sum w (p - o) = (sum w t) d),
each node's quad (the bound of the part of its support where its zero set
can lie) placed at the nearest depth a contributing hit can have so the
depth test against pass 1's buffer drops hidden nodes before shading, (3)
divide, normalize, shade over the rectangle (pixels without a pass-1 hit
get zeros). Shader variants are compiled on first use per (pass, the drawn
set's highest degree, the packed degree, culling, orientation). In
background mode call gpu_context.ensure_gpu_context() first.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from ..core.errors import SlimInputError
from ..core.model import SlimModel
from ..core.render import clip_region
from ..core.render.options import RenderOptions
from ..gpu.contract import COMPOSITE_SPEC, PASS3_SPEC, QUADS_PER_INSTANCE, ShaderSpec, node_shader_spec
from ..gpu.frame import frame_geometry, frame_uniforms, median_node_pixels
from .gpu_batches import node_batch, screen_batch
from .gpu_model import DrawnSet, GpuModel, drawn_set, upload_model
from .gpu_shaders_load import create_shader
from .gpu_targets import (FrameSlot, Scratch, TargetPool, float_buffer, float_texture, read_buffers, read_slot,
                          screen_rect)

# Below this median node size (pixels a side) each node is drawn as one
# triangle covering its rectangle (twice its area, half the triangles):
# llvmpipe's ~0.35 us per triangle then outweighs the extra fragments
# (measured crossover about 4.5 px; 18% faster at 200K nodes, 512x512).
SINGLE_TRIANGLE_BELOW_PX = 4.0
# The slot of renders that name none (scripts, tests, the CLI): never reused.
DEFAULT_SLOT = "__offscreen__"
# Pixels added on every side of an object's projected support box: the
# passes' own quads carry a 0.01 px margin (gpu/frame.py) and rounding.
CROP_MARGIN_PX = 1


class _GpuState:
    """Saves and restores the depth/blend state the passes change."""

    def __enter__(self):
        import gpu

        self.saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
        return self

    def __exit__(self, *exc):
        import gpu

        depth_test, depth_mask, blend = self.saved
        gpu.state.depth_test_set(depth_test)
        gpu.state.depth_mask_set(depth_mask)
        gpu.state.blend_set(blend)
        return False


class SlimGpuRenderer:
    """Caches shader variants, per-model textures, offscreen targets and
    each slot's last frame (gpu_targets.py)."""

    def __init__(self) -> None:
        self._shaders: dict = {}
        self._models: dict = {}
        self._pool = TargetPool()
        self._screen = None
        self._node_batches: dict = {}  # single_triangles -> batch
        self._last_slot = None  # the slot of the last render
        self._no_scene = None  # the 1x1 far-depth texture pass 1 reads without a scene depth
        self.upload_count = 0  # node-texture uploads so far (tests, stats)

    # --------------------------------------------------------------- models
    def model(self, owner, version, model, validated: bool = False) -> GpuModel:
        """The GPU copy of `model` for `owner`, uploaded only when `version`
        differs from the cached one. `model` may be a SlimModel or a
        zero-argument callable returning one (called only on a miss).
        `validated`: the caller has just validated it (the viewport's models
        come from datablock.model_from_mesh), so the upload skips that pass
        (0.4 s at a million nodes)."""
        cached = self._models.get(owner)
        if cached is not None and cached.version == version:
            return cached
        slim = model() if callable(model) else model
        if not isinstance(slim, SlimModel):
            raise SlimInputError(f"expected a SlimModel, got {type(slim).__name__}")
        gpu_model = upload_model(owner, version, slim, validated)
        self.upload_count += 1
        if cached is not None:
            self._pool.release_owner(owner)  # frames of the old data
        self._models[owner] = gpu_model
        return gpu_model

    def release(self, owner) -> None:
        """Forget `owner`'s textures and frames (the GPU memory goes with them)."""
        self._models.pop(owner, None)
        self._pool.release_owner(owner)

    def release_slots(self, predicate) -> None:
        """Forget the frames of the slots whose key satisfies `predicate`
        (e.g. those of a 3D view that was closed)."""
        self._pool.release(predicate)

    @property
    def slot_keys(self) -> list:
        return list(self._pool.slots)

    @property
    def scratch_sizes(self) -> list:
        return list(self._pool.scratch_sets)

    def free(self) -> None:
        """Drop every cached shader, texture, target and frame."""
        self._shaders.clear()
        self._models.clear()
        self._pool.free()
        self._screen = None
        self._node_batches.clear()
        self._last_slot = None
        self._no_scene = None

    # -------------------------------------------------------------- shaders
    def _shader(self, spec: ShaderSpec):
        shader = self._shaders.get(spec)
        if shader is None:
            shader = self._shaders[spec] = create_shader(spec)
        return shader

    def _pass_shaders(self, gm: GpuModel, cull: bool, raster_only: bool = False, degree: int | None = None):
        """The three pass shaders this model, drawn set (its highest
        `degree`, default the model's) and back-face culling need (compiled
        on first use)."""
        packed = gm.packing.max_degree
        deg = packed if degree is None else max(1, min(int(degree), packed))
        return (self._shader(node_shader_spec(1, deg, cull, gm.oriented, raster_only, packed)),
                self._shader(node_shader_spec(2, deg, cull, gm.oriented, raster_only, packed)),
                self._shader(PASS3_SPEC))

    def prepare(self, gpu_model: GpuModel, options: RenderOptions | None = None, node_ids=None) -> float:
        """Compile the variants a render of `node_ids` (default the leaves)
        will need ahead of it; returns ms."""
        t0 = time.perf_counter()
        index = drawn_set(gpu_model, node_ids)
        self._pass_shaders(gpu_model, (options or RenderOptions()).culling_for(gpu_model.oriented),
                           degree=index.max_degree)
        return (time.perf_counter() - t0) * 1e3

    def _screen_batch(self):
        if self._screen is None:
            self._screen = screen_batch()
        return self._screen

    def _node_batch(self, single_triangles: bool):
        if single_triangles not in self._node_batches:
            self._node_batches[single_triangles] = node_batch(single_triangles)
        return self._node_batches[single_triangles]

    # --------------------------------------------------------------- render
    def render(self, gpu_model: GpuModel, view_matrix, projection_matrix, width: int, height: int,
               options: RenderOptions | None = None, node_ids=None, timing: bool = False,
               raster_only: bool = False, primitive: str = "auto", slot=None, crop: bool = False,
               scene_depth=None, scene_key=None, clip_planes=None) -> dict:
        """Run the three passes into the offscreen targets; returns stats.
        timing=True waits for the GPU after each pass (ms_per_pass is then
        meaningful); raster_only swaps in the trivial fragment shaders (the
        bench's raster limit) under the real passes' depth state: its pass 2
        is depth-tested against the real pass 1 of the same frame (run
        first, untimed, when the targets do not hold it); primitive: "quad",
        "triangle" (one covering triangle per node) or "auto" (by the median
        node size on screen).
        slot: a key of the caller's (the viewport: (region, object)) under
        which the frame is kept: rendering the same model version, drawn
        set, matrices, options and size into the same slot again runs no
        pass (stats["cached"] is True) and composite_to_viewport(slot) draws
        it. Without a slot every call runs the passes.
        crop: run the passes on the model's screen rectangle only (its
        support box projected, plus CROP_MARGIN_PX), not the whole frame;
        the pixels are the same (stats["rect"]).
        scene_depth: a width x height R32F texture of the scene's window
        depth under this projection (the viewport's depth buffer): pass 1
        skips every node entirely behind it, so hidden surfaces cost next to
        nothing; the composited pixels stay the same, the read-back buffers
        lack what is hidden. It may be a zero-argument callable returning
        the texture, called only when the passes run. scene_key: the
        caller's token for that depth's content (part of the slot's key;
        None: the frame is never reused). clip_planes: the view's clipping
        region in model coordinates (core/render/clip_region.py), cut
        exactly along each ray; None: none."""
        if primitive not in ("auto", "quad", "triangle"):
            raise SlimInputError(f"primitive must be 'auto', 'quad' or 'triangle', got {primitive!r}")
        import gpu

        options = options or RenderOptions()
        width, height = int(width), int(height)
        if not (1 <= width <= 16384 and 1 <= height <= 16384):
            raise SlimInputError(f"render size must be 1..16384 pixels a side, got {width}x{height}")
        start = time.perf_counter()
        gm = gpu_model
        packing = gm.packing
        index = drawn_set(gm, node_ids)
        planes = clip_region.as_planes(clip_planes)
        cull = options.culling_for(gm.oriented, clipped=planes is not None)
        # What the frame is made of, compared before anything is computed: a
        # redraw of an unchanged slot costs this and the composite only.
        frame_key = (gm.owner, gm.version, index.serial, np.asarray(view_matrix, dtype=np.float64).tobytes(),
                     np.asarray(projection_matrix, dtype=np.float64).tobytes(), width, height, options.shading,
                     tuple(float(c) for c in options.base_color), None if options.solid is None else options.solid.key(),
                     cull, primitive, bool(crop), None if planes is None else planes.tobytes(),
                     None if scene_depth is None else (object() if scene_key is None else scene_key), raster_only)
        slot_key = DEFAULT_SLOT if slot is None else slot
        out = self._pool.slots.get(slot_key)
        if slot is not None and not raster_only and out is not None and out.key == frame_key:
            self._last_slot = slot_key
            out.stats = dict(out.stats, cached=True, ms_total=(time.perf_counter() - start) * 1e3,
                             ms_per_pass={}, cpu_ms_per_pass={}, timed=False, uploads=self.upload_count)
            return out.stats
        if callable(scene_depth):
            scene_depth = scene_depth()
        geom = frame_geometry(view_matrix, projection_matrix, packing.anchor)
        rect = (screen_rect(geom, packing.box_lo, packing.box_hi, width, height, CROP_MARGIN_PX) if crop
                else (0, 0, width, height))
        uniforms = frame_uniforms(geom, width, height, packing.box_lo, packing.box_hi, packing.nodes_per_row,
                                  index.packed.width, index.packed.count, options.shading, options.base_color,
                                  rect=rect, scene_depth=scene_depth is not None and not raster_only,
                                  solid=options.solid, clip_planes=planes)
        node_px = median_node_pixels(geom, index.median_radius, height)
        single_triangles = primitive == "triangle" or (primitive == "auto" and node_px < SINGLE_TRIANGLE_BELOW_PX)
        out = self._pool.slot(slot_key, width, height, rect)
        self._last_slot = slot_key
        out.key = None  # until the passes below have run
        if out.ubo is None:
            out.ubo = gpu.types.GPUUniformBuf(float_buffer(uniforms))
        else:
            out.ubo.update(float_buffer(uniforms))
        scratch = self._pool.scratch(width, height)
        shader1, shader2, shader3 = self._pass_shaders(gm, cull, raster_only, index.max_degree)
        batch = self._node_batch(single_triangles)
        if raster_only and scratch.real_pass1_of != frame_key[:-1]:
            with _GpuState():
                real1 = self._pass_shaders(gm, cull, degree=index.max_degree)[0]
                self._node_pass(real1, batch, gm, index, out, scratch.fb_pass1, rect, first=True,
                                scene=self._scene_texture(scene_depth))
            start = time.perf_counter()
        scratch.real_pass1_of = frame_key[:-1]
        ms, cpu_ms = {}, {}
        cpu_start = time.process_time()

        def finish(name, fb, t0):
            nonlocal cpu_start
            if timing:
                fb.read_color(0, 0, 1, 1, 4, 0, "FLOAT")  # waits until the pass is done
            ms[name] = (time.perf_counter() - t0) * 1e3
            # CPU time of the whole process (llvmpipe's threads included):
            # robust against other load on a shared machine.
            now = time.process_time()
            cpu_ms[name] = (now - cpu_start) * 1e3
            cpu_start = now

        with _GpuState():
            t0 = time.perf_counter()
            fb1 = self._pool.raster_pass1_target(scratch) if raster_only else scratch.fb_pass1
            self._node_pass(shader1, batch, gm, index, out, fb1, rect, first=True,
                            scene=None if raster_only else self._scene_texture(scene_depth))
            finish("pass1", fb1, t0)

            t0 = time.perf_counter()
            self._node_pass(shader2, batch, gm, index, out, scratch.fb_pass2, rect, first=False,
                            t_hat=None if raster_only else scratch.t_hat)
            finish("pass2", scratch.fb_pass2, t0)

            t0 = time.perf_counter()
            with out.fb_pass3.bind():
                # Every pixel of the rectangle is written: pixels without a
                # pass-1 hit (t-hat 0) get zeros, as if cleared.
                gpu.state.viewport_set(0, 0, rect[2], rect[3])
                gpu.state.depth_test_set("NONE")
                gpu.state.depth_mask_set(False)
                gpu.state.blend_set("NONE")
                shader3.bind()
                shader3.uniform_block("frame", out.ubo)
                shader3.uniform_sampler("sum_n_tex", scratch.sum_n)
                shader3.uniform_sampler("sum_t_tex", scratch.sum_t)
                shader3.uniform_sampler("t_hat_tex", scratch.t_hat)
                self._screen_batch().draw(shader3)
                finish("pass3", out.fb_pass3, t0)

        out.stats = {
            "nodes": gm.node_count,
            "drawn_nodes": index.packed.count,
            "width": width,
            "height": height,
            "rect": tuple(int(v) for v in rect),
            "cached": False,
            "scene_depth": scene_depth is not None and not raster_only,
            "ms_total": (time.perf_counter() - start) * 1e3,
            "ms_per_pass": ms,
            "cpu_ms_per_pass": cpu_ms,
            "timed": bool(timing),
            "max_degree": packing.max_degree,
            "drawn_max_degree": index.max_degree,
            "node_primitive": "triangle" if single_triangles else "quad",
            "median_node_px": node_px,
            "backface_culling": cull,
            "uploads": self.upload_count,
        }
        out.owner, out.rect, out.anchor, out.key = gm.owner, rect, packing.anchor, frame_key
        return out.stats

    def _scene_texture(self, scene_depth):
        """The scene depth pass 1 reads: the caller's, or 1x1 at the far end."""
        if scene_depth is not None:
            return scene_depth
        if self._no_scene is None:
            self._no_scene = float_texture(np.ones((1, 1, 1), dtype=np.float32), "R32F")
        return self._no_scene

    def _node_pass(self, shader, batch, gm: GpuModel, index: DrawnSet, out: FrameSlot, fb, rect,
                   first: bool, t_hat=None, scene=None) -> None:
        """Pass 1 (first: nearest hit under LESS, depth writes on, depth
        cleared) or pass 2 (additive blend, depth-tested against pass 1) into
        `fb`, only inside `rect` (scissor) when it is not the whole frame."""
        import gpu

        with fb.bind():
            scissor = rect[:2] != (0, 0) or (rect[2], rect[3]) != (out.width, out.height)
            gpu.state.viewport_set(0, 0, out.width, out.height)
            if scissor:
                gpu.state.scissor_test_set(True)
                gpu.state.scissor_set(*(int(v) for v in rect))
            try:
                if first:
                    fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
                else:
                    fb.clear(color=(0.0, 0.0, 0.0, 0.0))
                if index.packed.count:
                    gpu.state.depth_test_set("LESS" if first else "LESS_EQUAL")
                    gpu.state.depth_mask_set(first)
                    gpu.state.blend_set("NONE" if first else "ADDITIVE_PREMULT")
                    shader.bind()
                    shader.uniform_block("frame", out.ubo)
                    shader.uniform_sampler("node_index", index.texture)
                    shader.uniform_sampler("node_data", gm.texture)
                    if t_hat is not None:
                        shader.uniform_sampler("t_hat_tex", t_hat)
                    if scene is not None:
                        shader.uniform_sampler("scene_depth_tex", scene)
                    instances = -(-index.packed.count // QUADS_PER_INSTANCE)
                    batch.draw_instanced(shader, instance_start=0, instance_count=instances)
            finally:
                if scissor:
                    gpu.state.scissor_test_set(False)

    # ------------------------------------------------------------ read-back
    def _slot(self, slot) -> FrameSlot:
        key = self._last_slot if slot is None else slot
        out = self._pool.slots.get(key)
        if out is None or out.key is None:
            raise SlimInputError("nothing rendered yet")
        return out

    @property
    def _targets(self):
        """The last frame's framebuffers (tests): fb_pass1, fb_pass2 (region
        size) and fb_pass3 (the frame's rectangle)."""
        out = self._slot(None)
        scratch: Scratch = self._pool.scratch_sets[(out.width, out.height)]
        return SimpleNamespace(width=out.width, height=out.height, fb_pass1=scratch.fb_pass1,
                               fb_pass2=scratch.fb_pass2, fb_pass3=out.fb_pass3, fb_raster1=scratch.fb_raster1)

    def read_buffers(self, slot=None) -> dict:
        """The last frame's buffers (RENDERING.md), row 0 at the top (of
        `slot`, default the slot of the last render)."""
        return read_buffers(self._slot(slot))

    def read_color(self, slot=None) -> np.ndarray:
        """(H, W, 4) float32 shaded colour of the last frame, row 0 at the top."""
        return read_slot(self._slot(slot), 0)

    # ------------------------------------------------------------- viewport
    def composite_to_viewport(self, slot=None, depth_bias: float = 0.0, mesh_edges: bool = False) -> None:
        """Draw the frame of `slot` (default the last render's) into the
        currently bound framebuffer (its viewport the size of the frame) with
        true SLIM depth, over the frame's rectangle only. `depth_bias`: the
        written depth is the hit's moved this many model units towards the
        eye (viewport_look.depth_bias); `mesh_edges`: the silhouette's
        outermost pixels are not drawn (the render mesh under them is)."""
        import gpu

        key = self._last_slot if slot is None else slot
        out = self._pool.slots.get(key)
        if out is None or out.key is None:
            return
        shader = self._shader(COMPOSITE_SPEC)
        with _GpuState():
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            gpu.state.blend_set("NONE")
            shader.bind()
            shader.uniform_block("frame", out.ubo)
            shader.uniform_float("depth_bias", float(depth_bias))
            shader.uniform_float("mesh_edges", 1.0 if mesh_edges else 0.0)
            shader.uniform_sampler("color_tex", out.color)
            shader.uniform_sampler("geom_tex", out.geom)
            shader.uniform_sampler("normal_tex", out.normal)
            self._screen_batch().draw(shader)

    @property
    def last_stats(self) -> dict | None:
        out = self._pool.slots.get(self._last_slot)
        return None if out is None or out.key is None else out.stats
