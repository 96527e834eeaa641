"""The GPU billboard passes of docs/RENDERING.md in Blender's `gpu` module.

Viewport / offscreen API (details in docs/GPU.md):

    renderer = SlimGpuRenderer()
    gm = renderer.model(owner, version, model_or_factory)
        # Uploads the node texture only when `version` changes for `owner`
        # (e.g. owner = mesh.session_uid, version = the data version); a
        # factory (zero-argument callable) is only called on a cache miss.
    renderer.prepare(gm, options)        # optional: compile the variants ahead
    stats = renderer.render(gm, view_matrix, projection_matrix, width, height,
                            options=None, node_ids=None, timing=False)
        # view_matrix: model -> view (viewport: region_data.view_matrix @
        # object.matrix_world, non-uniform scale allowed); projection: an
        # OpenGL perspective/orthographic matrix (region_data.window_matrix),
        # 0 < near. Renders into the renderer's own float targets
        # (reallocated only when the size changes). node_ids: the drawn nodes
        # (default the leaves; indices or a boolean mask, e.g. an LOD cut); a
        # new set replaces a small index texture, never the node texture.
    renderer.composite_to_viewport()
        # Draws the last frame's shaded colour into the bound framebuffer
        # (viewport width x height) with gl_FragDepth of the SLIM hit under
        # the same matrices (depth test LESS_EQUAL, depth writes on), so
        # scene objects and the surface occlude each other; restores state.
    buffers = renderer.read_buffers()   # mask, depth, position, normal, color, weight
    renderer.release(owner); renderer.free()

Per frame only the uniform buffer changes. Passes: (1) nearest accepted hit
with Z correction (t-hat into an R32F target), (2) ADDITIVE_PREMULT blend
of (w n, w) and w t into an RGBA32F and an R32F target at once (t: distance
from the pixel's ray start o, where the model's depth range begins, so
sum w (p - o) = (sum w t) d), each node's quad (the bound of the part of its
support where its zero set can lie) placed
at the nearest depth a contributing hit can have so the depth test against
pass 1's buffer drops hidden nodes before shading, (3) full
screen divide, normalize, shade (pixels without a pass-1 hit are skipped by
the depth test). Shader variants are compiled on first use per (pass, max
degree, culling, orientation). In background mode call
gpu_context.ensure_gpu_context() first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import SlimInputError
from ..core.model import SlimModel
from ..core.render.options import RenderOptions
from ..gpu.contract import COMPOSITE_SPEC, PASS3_SPEC, QUADS_PER_INSTANCE, ShaderSpec, node_shader_spec
from ..gpu.frame import frame_geometry, frame_uniforms
from ..gpu.node_textures import IndexTexture, NodeTexture, pack_index, pack_nodes
from .gpu_batches import node_batch, screen_batch
from .gpu_shaders_load import create_shader

# Below this median node size (pixels a side) each node is drawn as one
# triangle covering its rectangle (twice its area, half the triangles):
# llvmpipe's ~0.35 us per triangle then outweighs the extra fragments
# (measured crossover about 4.5 px; 18% faster at 200K nodes, 512x512).
SINGLE_TRIANGLE_BELOW_PX = 4.0


@dataclass
class GpuModel:
    """A model's node texture on the GPU (returned by SlimGpuRenderer.model)."""

    owner: object
    version: object
    packing: NodeTexture
    texture: object  # gpu.types.GPUTexture
    node_count: int
    oriented: bool
    leaf_ids: np.ndarray
    radii: np.ndarray
    index: IndexTexture | None = None
    index_median_radius: float = 0.0
    index_ids: np.ndarray | None = None
    index_texture: object = None

    @property
    def max_degree(self) -> int:
        return self.packing.max_degree


@dataclass
class _Targets:
    width: int
    height: int
    t_hat: object
    depth: object
    sum_n: object
    sum_t: object
    color: object
    geom: object
    normal: object
    fb_pass1: object
    fb_pass2: object
    fb_pass3: object
    fb_raster1: object = None  # t_hat + a depth buffer of its own (raster_only pass 1)
    real_pass1_of: object = None  # the frame whose real pass-1 depth `depth` holds


@dataclass
class _LastFrame:
    model: GpuModel
    anchor: np.ndarray
    shading: str
    stats: dict = field(default_factory=dict)


def _float_buffer(array: np.ndarray):
    import gpu

    flat = np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
    return gpu.types.Buffer("FLOAT", flat.size, flat)


def _float_texture(array: np.ndarray, fmt: str):
    import gpu

    height, width = array.shape[:2]
    return gpu.types.GPUTexture((width, height), format=fmt, data=_float_buffer(array))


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
    """Caches shader variants, per-model textures and offscreen targets."""

    def __init__(self) -> None:
        self._shaders: dict = {}
        self._models: dict = {}
        self._targets: _Targets | None = None
        self._ubo = None
        self._screen = None
        self._node_batches: dict = {}  # single_triangles -> batch
        self._last: _LastFrame | None = None
        self.upload_count = 0  # node-texture uploads so far (tests, stats)

    # --------------------------------------------------------------- models
    def model(self, owner, version, model) -> GpuModel:
        """The GPU copy of `model` for `owner`, uploaded only when `version`
        differs from the cached one. `model` may be a SlimModel or a
        zero-argument callable returning one (called only on a miss)."""
        cached = self._models.get(owner)
        if cached is not None and cached.version == version:
            return cached
        slim = model() if callable(model) else model
        if not isinstance(slim, SlimModel):
            raise SlimInputError(f"expected a SlimModel, got {type(slim).__name__}")
        slim.validate()  # NaN or bad degrees would become garbage pixels
        packing = pack_nodes(slim)
        texture = _float_texture(packing.data, "RGBA32F")
        self.upload_count += 1
        gpu_model = GpuModel(owner, version, packing, texture, slim.node_count, slim.oriented,
                             slim.leaf_indices(), slim.radii.copy())
        self._models[owner] = gpu_model
        return gpu_model

    def release(self, owner) -> None:
        """Forget `owner`'s textures (the GPU memory goes with them)."""
        self._models.pop(owner, None)
        if self._last is not None and self._last.model.owner == owner:
            self._last = None

    def free(self) -> None:
        """Drop every cached shader, texture and target."""
        self._shaders.clear()
        self._models.clear()
        self._targets = None
        self._ubo = None
        self._screen = None
        self._node_batches.clear()
        self._last = None

    # -------------------------------------------------------------- shaders
    def _shader(self, spec: ShaderSpec):
        shader = self._shaders.get(spec)
        if shader is None:
            shader = self._shaders[spec] = create_shader(spec)
        return shader

    def _pass_shaders(self, gm: GpuModel, options: RenderOptions, raster_only: bool = False):
        """The three pass shaders this model and these options need
        (compiled on first use)."""
        cull = options.culling_for(gm.oriented)
        deg = gm.packing.max_degree
        return (self._shader(node_shader_spec(1, deg, cull, gm.oriented, raster_only)),
                self._shader(node_shader_spec(2, deg, cull, gm.oriented, raster_only)),
                self._shader(PASS3_SPEC))

    def prepare(self, gpu_model: GpuModel, options: RenderOptions | None = None) -> float:
        """Compile the variants a render will need ahead of it; returns ms."""
        t0 = time.perf_counter()
        self._pass_shaders(gpu_model, options or RenderOptions())
        return (time.perf_counter() - t0) * 1e3

    def _screen_batch(self):
        if self._screen is None:
            self._screen = screen_batch()
        return self._screen

    def _node_batch(self, single_triangles: bool):
        if single_triangles not in self._node_batches:
            self._node_batches[single_triangles] = node_batch(single_triangles)
        return self._node_batches[single_triangles]

    # -------------------------------------------------------------- targets
    def _ensure_targets(self, width: int, height: int) -> _Targets:
        t = self._targets
        if t is not None and (t.width, t.height) == (width, height):
            return t
        import gpu

        def texture(fmt):
            return gpu.types.GPUTexture((width, height), format=fmt)

        # One-channel targets where one float is enough: llvmpipe's cost per
        # fragment follows the bytes written and blended.
        t_hat, sum_t = texture("R32F"), texture("R32F")
        sum_n, color, geom, normal = (texture("RGBA32F") for _ in range(4))
        depth = texture("DEPTH_COMPONENT32F")
        fb1 = gpu.types.GPUFrameBuffer(color_slots=(t_hat,), depth_slot=depth)
        fb2 = gpu.types.GPUFrameBuffer(color_slots=(sum_n, sum_t), depth_slot=depth)
        fb3 = gpu.types.GPUFrameBuffer(color_slots=(color, geom, normal), depth_slot=depth)
        self._targets = _Targets(width, height, t_hat, depth, sum_n, sum_t, color, geom, normal, fb1, fb2, fb3)
        return self._targets

    def _index_for(self, gm: GpuModel, node_ids) -> IndexTexture:
        """The index texture of the drawn set, rebuilt only when it changes.
        node_ids as for core.raycast.render: indices (duplicates dropped) or
        a boolean mask; None = the leaves."""
        given = gm.leaf_ids if node_ids is None else np.asarray(node_ids)
        if gm.index is not None and gm.index_ids is not None and (
                given is gm.index_ids or (given.shape == gm.index_ids.shape and np.array_equal(given, gm.index_ids))):
            return gm.index
        ids = given
        if node_ids is not None:
            if ids.dtype == bool:
                if ids.shape != (gm.node_count,):
                    raise SlimInputError(f"node_ids mask has shape {ids.shape} for {gm.node_count} nodes")
                ids = np.flatnonzero(ids)
            elif ids.ndim == 1 and ids.size and np.issubdtype(ids.dtype, np.integer):
                ids = np.unique(ids)
        index = pack_index(ids, gm.node_count)
        gm.index_texture = _float_texture(index.data[..., None], "R32F") if index.count else None
        gm.index, gm.index_ids = index, given.copy()
        gm.index_median_radius = float(np.median(gm.radii[ids])) if index.count else 0.0
        return index

    # --------------------------------------------------------------- render
    def render(self, gpu_model: GpuModel, view_matrix, projection_matrix, width: int, height: int,
               options: RenderOptions | None = None, node_ids=None, timing: bool = False,
               raster_only: bool = False, primitive: str = "auto") -> dict:
        """Run the three passes into the offscreen targets; returns stats.
        timing=True waits for the GPU after each pass (ms_per_pass is then
        meaningful); raster_only swaps in the trivial fragment shaders (the
        bench's raster limit) under the real passes' depth state: its pass 2
        is depth-tested against the real pass 1 of the same frame (run
        first, untimed, when the targets do not hold it); primitive: "quad", "triangle" (one covering
        triangle per node) or "auto" (by the median node size on screen)."""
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
        index = self._index_for(gm, node_ids)
        geom = frame_geometry(view_matrix, projection_matrix, packing.anchor)
        uniforms = frame_uniforms(geom, width, height, packing.box_lo, packing.box_hi, packing.nodes_per_row,
                                  index.width, index.count, options.shading, options.base_color)
        if self._ubo is None:
            self._ubo = gpu.types.GPUUniformBuf(_float_buffer(uniforms))
        else:
            self._ubo.update(_float_buffer(uniforms))
        targets = self._ensure_targets(width, height)
        shader1, shader2, shader3 = self._pass_shaders(gm, options, raster_only)
        cull = options.culling_for(gm.oriented)
        deg = packing.max_degree
        node_px = _median_node_pixels(geom, gm.index_median_radius, height)
        single_triangles = primitive == "triangle" or (primitive == "auto" and node_px < SINGLE_TRIANGLE_BELOW_PX)
        batch = self._node_batch(single_triangles)
        frame_key = (gm.owner, gm.version, id(index), uniforms.tobytes(), cull)
        if raster_only and targets.real_pass1_of != frame_key:
            with _GpuState():
                self._pass1(self._pass_shaders(gm, options)[0], batch, gm, index, targets.fb_pass1)
            start = time.perf_counter()
        targets.real_pass1_of = frame_key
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
            fb1 = self._raster_pass1_target(targets) if raster_only else targets.fb_pass1
            self._pass1(shader1, batch, gm, index, fb1)
            finish("pass1", fb1, t0)

            t0 = time.perf_counter()
            with targets.fb_pass2.bind():
                targets.fb_pass2.clear(color=(0.0, 0.0, 0.0, 0.0))
                gpu.state.viewport_set(0, 0, width, height)
                if index.count:
                    gpu.state.depth_test_set("LESS_EQUAL")
                    gpu.state.depth_mask_set(False)
                    gpu.state.blend_set("ADDITIVE_PREMULT")
                    if not raster_only:
                        shader2.uniform_sampler("t_hat_tex", targets.t_hat)
                    self._draw_nodes(shader2, batch, gm, index)
                finish("pass2", targets.fb_pass2, t0)

            t0 = time.perf_counter()
            with targets.fb_pass3.bind():
                # Pixels without a pass-1 hit keep the cleared depth 1.0: the
                # full-screen quad at depth 1 fails GREATER there and they are
                # never shaded (they stay cleared: no hit, weight 0).
                targets.fb_pass3.clear(color=(0.0, 0.0, 0.0, 0.0))
                gpu.state.viewport_set(0, 0, width, height)
                gpu.state.depth_test_set("GREATER")
                gpu.state.depth_mask_set(False)
                gpu.state.blend_set("NONE")
                shader3.bind()
                shader3.uniform_block("frame", self._ubo)
                shader3.uniform_sampler("sum_n_tex", targets.sum_n)
                shader3.uniform_sampler("sum_t_tex", targets.sum_t)
                self._screen_batch().draw(shader3)
                finish("pass3", targets.fb_pass3, t0)

        stats = {
            "nodes": gm.node_count,
            "drawn_nodes": index.count,
            "width": width,
            "height": height,
            "ms_total": (time.perf_counter() - start) * 1e3,
            "ms_per_pass": ms,
            "cpu_ms_per_pass": cpu_ms,
            "timed": bool(timing),
            "max_degree": deg,
            "node_primitive": "triangle" if single_triangles else "quad",
            "median_node_px": node_px,
            "backface_culling": cull,
            "uploads": self.upload_count,
        }
        self._last = _LastFrame(gm, packing.anchor, options.shading, stats)
        return stats

    def _pass1(self, shader, batch, gm: GpuModel, index: IndexTexture, fb) -> None:
        """Pass 1 into `fb`: nearest hit under LESS, depth writes on."""
        import gpu

        with fb.bind():
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.viewport_set(0, 0, self._targets.width, self._targets.height)
            if index.count:
                gpu.state.depth_test_set("LESS")
                gpu.state.depth_mask_set(True)
                gpu.state.blend_set("NONE")
                self._draw_nodes(shader, batch, gm, index)

    def _raster_pass1_target(self, t: _Targets):
        """t-hat with a depth buffer of its own, so the raster limit's pass 1
        leaves the real pass 1's depth for its pass 2 and pass 3."""
        if t.fb_raster1 is None:
            import gpu

            depth = gpu.types.GPUTexture((t.width, t.height), format="DEPTH_COMPONENT32F")
            t.fb_raster1 = gpu.types.GPUFrameBuffer(color_slots=(t.t_hat,), depth_slot=depth)
        return t.fb_raster1

    def _draw_nodes(self, shader, batch, gm: GpuModel, index: IndexTexture) -> None:
        shader.bind()
        shader.uniform_block("frame", self._ubo)
        shader.uniform_sampler("node_index", gm.index_texture)
        shader.uniform_sampler("node_data", gm.texture)
        instances = -(-index.count // QUADS_PER_INSTANCE)
        batch.draw_instanced(shader, instance_start=0, instance_count=instances)

    # ------------------------------------------------------------ read-back
    def read_buffers(self) -> dict:
        """The last frame's buffers (RENDERING.md), row 0 at the top."""
        if self._last is None or self._targets is None:
            raise SlimInputError("nothing rendered yet")
        t = self._targets
        color, geom, normal = (_read_rgba(t.fb_pass3, slot, t.width, t.height) for slot in range(3))
        mask = color[..., 3] > 0.5
        anchor = self._last.anchor
        position = np.where(mask[..., None], geom[..., :3].astype(np.float64) + anchor, 0.0)
        return {
            "mask": mask,
            "depth": np.where(mask, geom[..., 3], np.inf).astype(np.float32),
            "position": position.astype(np.float32),
            "normal": np.where(mask[..., None], normal[..., :3], 0.0).astype(np.float32),
            "color": np.where(mask[..., None], color, 0.0).astype(np.float32),
            "weight": normal[..., 3].astype(np.float32),
        }

    def read_color(self) -> np.ndarray:
        """(H, W, 4) float32 shaded colour of the last frame, row 0 at the top."""
        t = self._targets
        if self._last is None or t is None:
            raise SlimInputError("nothing rendered yet")
        return _read_rgba(t.fb_pass3, 0, t.width, t.height)

    # ------------------------------------------------------------- viewport
    def composite_to_viewport(self) -> None:
        """Draw the last frame into the currently bound framebuffer (its
        viewport the size of the frame) with true SLIM depth."""
        import gpu

        if self._last is None or self._targets is None:
            return
        shader = self._shader(COMPOSITE_SPEC)
        with _GpuState():
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            gpu.state.blend_set("NONE")
            shader.bind()
            shader.uniform_block("frame", self._ubo)
            shader.uniform_sampler("color_tex", self._targets.color)
            shader.uniform_sampler("geom_tex", self._targets.geom)
            self._screen_batch().draw(shader)

    @property
    def last_stats(self) -> dict | None:
        return None if self._last is None else self._last.stats


def _median_node_pixels(geom, median_radius: float, height: int) -> float:
    """Rough on-screen diameter (pixels) of a median drawn node seen at the
    anchor's depth; large (quads) when the anchor is not in front."""
    scale = np.linalg.svd(geom.model_view[:3, :3], compute_uv=False)[0]
    focal_px = abs(geom.projection[1, 1]) * 0.5 * height
    if not geom.perspective:
        return 2.0 * median_radius * scale * focal_px
    depth = float(geom.depth_row[3])  # the anchor is the origin of the relative frame
    if depth <= geom.near:
        return float("inf")
    return 2.0 * median_radius * scale * focal_px / depth


def _read_rgba(fb, slot: int, width: int, height: int) -> np.ndarray:
    """(H, W, 4) float32, row 0 at the top. The Buffer is flattened before
    numpy sees it: asarray of a multi-dimensional Buffer scrambles pixels."""
    buf = fb.read_color(0, 0, width, height, 4, slot, "FLOAT")
    buf.dimensions = width * height * 4
    img = np.array(buf, dtype=np.float32).reshape(height, width, 4)
    return img[::-1].copy()
