"""Drawing SLIM objects into the 3D viewport (and any bound framebuffer).

One SpaceView3D POST_VIEW handler. Per visible SLIM object it runs the GPU
passes (gpu_renderer.py) with the region's view matrix times the object's
world matrix and the region's window matrix, on the object's screen
rectangle only (its support box projected), then composites the shaded
result into the bound framebuffer with the SLIM hit's depth, so scene
objects and the surface occlude each other where each is in front.

Each (region, object) keeps its last frame in the renderer (a slot): a
redraw with the same view, region size, data version, drawn set and
options only composites it (ObjectStats.cached); moving another object,
a panel redraw or hovering costs a composite. A closed 3D view's slots go
with it (checked on a new region and every REGION_CHECK_DRAWS draws).
With SCENE_DEPTH_REJECTION (on), the nodes of each cut that lie entirely
behind the scene's depth are dropped before any pass (viewport_occlusion.py:
the bound depth read once per frame, before any composite, only when some
object's view or cut or the scene changed); an object with no node left
runs no pass. What the scene's depth holds is keyed by a serial bumped on
every depsgraph update plus the view's shading settings; a frame itself
depends only on the drawn set, so it stays cached while that is unchanged.

Caches live in one ViewportCache, `CACHE`, never as Python references to
Blender data (undo invalidates those): validated models keyed by mesh
session_uid and tagged with the mesh's `slim_version` and a session epoch
bumped on undo and file load; the renderer's node textures, keyed the same;
LOD cutters per object (the cut depends on the view). Entries of deleted
objects are dropped on the next depsgraph update. With no SLIM object in the
file the handler returns at once: no renderer, no GPU work, no allocation.
Writing moved carriers back into the node arrays is sync.py's job.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.errors import SlimError
from ..core.lod.cut import LodCutter, LodSettings, ViewSpec
from ..core.model import SlimModel
from ..core.render import clip_region
from ..core.render.options import RenderOptions
from . import datablock, viewport_look
from .viewport_occlusion import OcclusionCulling, Request
from .viewport_spheres import draw_support_spheres

RECENT_FRAMES = 15  # draw times kept per object for the panel's median
# On: the drawn nodes entirely behind the scene's depth are culled on the
# CPU before any pass (viewport_occlusion.py), so a hidden object runs no
# pass; the composite is the same. It costs a depth read-back (of the
# nodes' screen area) and an O(nodes) test whenever the view, a cut or the
# scene changed, never on an idle redraw, and a frame whose visible set is
# unchanged stays cached. The bench's "Occlusion" table measures it
# (docs/benchmarks.md, `make bench SECTIONS=frames`). Per-fragment rejection (gpu_renderer.render's
# scene_depth) measured no gain on llvmpipe and the viewport leaves it out.
SCENE_DEPTH_REJECTION = True
# Draws between two looks for closed 3D views (their frames are freed): a
# walk over the windows' areas, cheap, but not for every frame.
REGION_CHECK_DRAWS = 64


@dataclass
class ObjectStats:
    """Live figures for the panel (per object)."""

    nodes: int = 0
    leaves: int = 0  # of the drawn model; 0 until it is read
    drawn_nodes: int = 0
    frames: int = 0
    culled: bool = False
    occluded: int = 0  # nodes of the cut behind the scene's depth, not drawn
    cached: bool = False  # the last frame was served from the frame cache (only composited)
    error: str = ""
    recent_ms: deque = field(default_factory=lambda: deque(maxlen=RECENT_FRAMES))

    @property
    def ms(self) -> float:
        """Median draw time of the recent drawn frames (CPU side: the GPU
        may still be working when the call returns; frames served from the
        cache are not counted); the first frame, which compiles shaders,
        soon drops out."""
        return float(np.median(self.recent_ms)) if self.recent_ms else 0.0


@dataclass
class _ModelEntry:
    version: tuple
    model: SlimModel | None
    error: str = ""
    recheck: bool = False  # the mesh was tagged: compare before trusting the cache
    leaves: int = 0

    def __post_init__(self) -> None:
        if self.model is not None:
            self.leaves = int(self.model.is_leaf.sum())  # once per model, not per frame


class ViewportCache:
    """Everything the viewport keeps between frames, keyed by session_uid
    (never Python references to Blender data: undo invalidates those):
    `models` (mesh -> _ModelEntry), `cutters` (object -> LodCutter),
    `stats` (object -> ObjectStats), `occlusion` (each (region, object)
    slot's last occlusion result), the support-sphere batches, the list of
    SLIM objects (`slim_refs`, None: rescan), the session `epoch` and the
    GPU renderer with its node textures. One instance, `CACHE`."""

    def __init__(self) -> None:
        self.draw_handle = None
        self.epoch = 0
        self.models: dict[int, _ModelEntry] = {}
        self.cutters: dict[int, LodCutter] = {}
        self.stats: dict[int, ObjectStats] = {}
        self.sphere_batches: dict[int, tuple] = {}
        self.slim_refs: list | None = None  # (name, library path) of every SLIM object
        self.regions: set = set()  # region keys whose frames the renderer holds
        self.draws = 0
        self.scene_serial = 0  # bumped on every depsgraph update: the scene's depth may have changed
        self.occlusion = OcclusionCulling()  # each slot's last occlusion result
        self._renderer = None

    # ------------------------------------------------------------ renderer
    @property
    def has_renderer(self) -> bool:
        return self._renderer is not None

    def renderer(self):
        """The shared GPU renderer, created on first use."""
        if self._renderer is None:
            from .gpu_renderer import SlimGpuRenderer

            self._renderer = SlimGpuRenderer()
        return self._renderer

    # ---------------------------------------------------------- lifecycle
    def free(self) -> None:
        """Drop every cache and the renderer (unregister)."""
        self._clear()
        self.stats.clear()
        self._renderer = None

    def invalidate(self) -> None:
        """Undo, redo and file loads: arrays may have changed under the same
        session_uid, so everything is read and uploaded again when next drawn."""
        self.epoch += 1
        self._clear()

    def _clear(self) -> None:
        self.models.clear()
        self.cutters.clear()
        self.sphere_batches.clear()
        if self._renderer is not None:
            self._renderer.free()
        self.occlusion.free()
        self.slim_refs = None
        self.regions.clear()

    def note_region(self, region_key) -> None:
        """Called per draw: on a new region and every REGION_CHECK_DRAWS
        draws, the frames of regions that no longer exist are freed."""
        self.draws += 1
        if region_key in self.regions and self.draws % REGION_CHECK_DRAWS:
            return
        live = _live_region_keys() | {region_key}
        self.regions = (self.regions & live) | {region_key}
        def closed(slot) -> bool:
            return slot[0] is not None and slot[0] not in live

        self.occlusion.release(closed)
        if self._renderer is not None:
            self._renderer.release_slots(closed)

    def on_depsgraph_update(self, depsgraph) -> None:
        """Geometry updates also come without any change to the arrays (a new
        linked duplicate re-tags the shared mesh), so the next draw compares
        the arrays with the cached model before reading and uploading again.
        Deleted objects' entries are dropped."""
        self.scene_serial += 1
        for update in depsgraph.updates:
            if update.is_updated_geometry and isinstance(update.id, bpy.types.Mesh):
                entry = self.models.get(update.id.original.session_uid)
                if entry is not None:
                    entry.recheck = True
        if depsgraph.id_type_updated('OBJECT') or depsgraph.id_type_updated('MESH'):
            self.slim_refs = None
            if self.models or self.stats:
                self._drop_deleted()

    def _forget_mesh(self, uid: int) -> None:
        if self.models.pop(uid, None) is not None and self._renderer is not None:
            self._renderer.release(uid)
        self.sphere_batches.pop(uid, None)

    def _drop_deleted(self) -> None:
        objects = [o for o in bpy.data.objects if datablock.is_slim_object(o)]
        meshes = {o.data.session_uid for o in objects}
        uids = {o.session_uid for o in objects}
        for uid in [u for u in self.models if u not in meshes]:
            self._forget_mesh(uid)
        for table in (self.cutters, self.stats):
            for uid in [u for u in table if u not in uids]:
                del table[uid]
        self.occlusion.release(lambda slot: slot[1] not in uids)
        if self._renderer is not None:
            self._renderer.release_slots(lambda slot: slot[1] not in uids)

    # ------------------------------------------------------------- lookups
    def stats_for(self, obj) -> ObjectStats:
        stats = self.stats.get(obj.session_uid)
        if stats is None:
            stats = ObjectStats(nodes=obj.slim.node_count)
            entry = self.models.get(obj.data.session_uid) if obj.type == 'MESH' else None
            if entry is not None:
                stats.error = entry.error
        return stats

    def model_entry(self, mesh) -> _ModelEntry:
        """The mesh's validated model, read once per data version; a corrupt
        block gives an entry with `error` set (reported once, never raised)."""
        uid = mesh.session_uid
        version = (datablock.data_version(mesh), self.epoch)
        entry = self.models.get(uid)
        if entry is not None and entry.version == version:
            if not entry.recheck:
                return entry
            if entry.model is not None and datablock.mesh_matches_model(mesh, entry.model):
                entry.recheck = False
                return entry
        if entry is not None and self._renderer is not None:
            self._renderer.release(uid)
        self.sphere_batches.pop(uid, None)
        try:
            entry = _ModelEntry(version, datablock.model_from_mesh(mesh))
        except SlimError as exc:
            entry = _ModelEntry(version, None, str(exc))
            print(f"SLIM: not drawing mesh '{mesh.name}': {exc}", file=sys.stderr)
        self.models[uid] = entry
        return entry

    def live_slim_objects(self) -> list:
        if self.slim_refs is None:
            self.slim_refs = [(o.name, o.library.filepath if o.library else None)
                              for o in bpy.data.objects if datablock.is_slim_object(o)]
        found = []
        for ref in self.slim_refs:
            obj = bpy.data.objects.get(ref)
            if obj is None or not datablock.is_slim_object(obj):
                self.slim_refs = None  # renamed or deleted: rescan next frame
                continue
            found.append(obj)
        return found


CACHE = ViewportCache()


# ------------------------------------------------------------ registration
def add_draw_handler() -> None:
    if CACHE.draw_handle is None:
        CACHE.draw_handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), 'WINDOW', 'POST_VIEW')


def remove_draw_handler() -> None:
    if CACHE.draw_handle is not None:
        try:
            bpy.types.SpaceView3D.draw_handler_remove(CACHE.draw_handle, 'WINDOW')
        except (AttributeError, ValueError):  # at exit bpy.types may already be torn down
            pass
        CACHE.draw_handle = None


def stats_for(obj) -> ObjectStats:
    """What the panels show for `obj` (see ObjectStats)."""
    return CACHE.stats_for(obj)


# ----------------------------------------------------------------- drawing
def _draw_callback() -> None:
    if CACHE.slim_refs is not None and not CACHE.slim_refs:
        return  # no SLIM object in the file: nothing to do
    context = bpy.context
    rv3d, region = context.region_data, context.region
    if rv3d is None or region is None:
        return
    try:
        key = region.as_pointer()
        CACHE.note_region(key)
        draw_view(context.view_layer, context.space_data, rv3d.view_matrix, rv3d.window_matrix,
                  region.width, region.height, region_key=key,
                  clip_planes=viewport_look.view_clip_planes(rv3d))
    except Exception as exc:  # a draw handler must never take the viewport down
        print(f"SLIM: viewport drawing failed: {exc}", file=sys.stderr)


def visible_slim_objects(view_layer, space=None) -> list:
    """SLIM objects shown in this view layer (and local view of `space`):
    not hidden, not disabled in viewports, not in an excluded or hidden
    collection."""
    return [o for o in CACHE.live_slim_objects() if o.visible_get(view_layer=view_layer, viewport=space)]


def _live_region_keys() -> set:
    """The keys (as_pointer) of every 3D view's main region in every window."""
    wm = bpy.context.window_manager
    keys = set()
    for window in wm.windows if wm is not None else ():
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                keys.update(r.as_pointer() for r in area.regions if r.type == 'WINDOW')
    return keys


def draw_view(view_layer, space, view_matrix, window_matrix, width: int, height: int,
              region_key=None, clip_planes=None) -> list[ObjectStats]:
    """What the draw handler does for one 3D view region (`region_key`
    tells regions apart: each keeps its own frames; `clip_planes`: the
    region's Alt+B clipping region, world planes, or None)."""
    objects = [o for o in visible_slim_objects(view_layer, space) if viewport_look.preview_shows(o, space)]
    if not objects:
        return []
    scene_key = (CACHE.scene_serial, _space_signature(space)) if SCENE_DEPTH_REJECTION else None
    return draw_objects(objects, np.array(view_matrix), np.array(window_matrix), width, height, region_key,
                        scene_key=scene_key, space=space, clip_planes=clip_planes)


def _space_signature(space) -> tuple | None:
    """The view settings that change what the depth buffer holds."""
    if space is None:
        return None
    shading, overlay = space.shading, space.overlay
    return (shading.type, shading.show_xray, shading.show_xray_wireframe, shading.show_backface_culling,
            shading.light, shading.color_type, overlay.show_overlays, space.clip_start, space.clip_end)


def preview_color(obj) -> tuple:
    """The colour the preview shades with: the active material's viewport
    colour (Material.diffuse_color, what Blender's solid mode shows) when the
    object has one, else the SLIM settings' colour."""
    material = obj.active_material
    if material is not None:
        return tuple(float(c) for c in material.diffuse_color[:3])
    return tuple(obj.slim.color)


def options_for(obj) -> RenderOptions:
    return RenderOptions(shading=obj.slim.shading, base_color=preview_color(obj))


def lod_settings_for(obj) -> LodSettings:
    s = obj.slim
    pixels = s.lod_error_pixels if s.lod_mode == 'error' else s.lod_radius_pixels
    return LodSettings(enabled=s.use_lod, mode=s.lod_mode, pixels=pixels, cull=True)


def draw_objects(objects, view_matrix, projection_matrix, width: int, height: int,
                 region_key=None, scene_key=None, space=None, clip_planes=None) -> list[ObjectStats]:
    """Draw SLIM objects into the bound framebuffer (its viewport width x
    height, with a depth buffer), composited with depth. `view_matrix`:
    world -> view, `projection_matrix`: OpenGL clip (Blender's window_matrix,
    Object.calc_matrix_camera). Returns each object's stats; objects that are
    corrupt, empty, entirely outside the view or (with SCENE_DEPTH_REJECTION)
    entirely behind the scene's depth cost no GPU pass; an object whose
    frame in `region_key`'s view is unchanged is only composited. With
    SCENE_DEPTH_REJECTION the bound depth is read (once, before any
    composite) whenever some object's view, cut or `scene_key` (the
    caller's token of the scene's depth; None: read every frame) changed.
    `space`: the 3D view drawn into (viewport_look.py: Blender's Solid
    lighting and colours, the depth bias over the render mesh); None for
    offscreen targets (the objects' own options). `clip_planes`: world
    planes of a clipping region (core/render/clip_region.py) that cuts
    every object exactly; an object entirely outside it costs no pass."""
    view, proj = positive_near(np.asarray(view_matrix, dtype=np.float64),
                               np.asarray(projection_matrix, dtype=np.float64))
    perspective = proj[3, 3] == 0.0
    out = []
    shown_before = [_shown(CACHE.stats.get(obj.session_uid)) for obj in objects]
    jobs = []  # (obj, stats, entry, model_view, cut, start): objects with nodes to draw
    for obj in objects:
        stats = CACHE.stats.setdefault(obj.session_uid, ObjectStats())
        stats.nodes = obj.slim.node_count
        out.append(stats)
        entry = CACHE.model_entry(obj.data)
        stats.error = entry.error
        stats.occluded = 0
        if entry.model is None:
            stats.drawn_nodes = 0
            continue
        stats.leaves = entry.leaves
        start = time.perf_counter()
        matrix_world = np.array(obj.matrix_world, dtype=np.float64)
        model_view = view @ matrix_world
        planes = clip_region.transformed(clip_planes, matrix_world)
        stats.culled = not _box_in_view(proj @ model_view, obj.bound_box, planes)
        stats.cached = False
        if stats.culled:
            stats.drawn_nodes = 0
            continue
        cutter = CACHE.cutters.get(obj.session_uid)
        if cutter is None:
            cutter = CACHE.cutters[obj.session_uid] = LodCutter(entry.model, entry.version)
        cutter.update(entry.model, entry.version)
        cutter.frozen = obj.slim.lod_freeze
        cut = cutter.cut(ViewSpec(model_view, proj, width, height, perspective), lod_settings_for(obj))
        stats.drawn_nodes = cut.drawn
        if cut.drawn:
            jobs.append((obj, stats, entry, model_view, cut.node_ids, start, planes))
    if SCENE_DEPTH_REJECTION and jobs:
        # Supports grown by the composite's depth bias (margin): a node just
        # behind the object's own render mesh may still hold the visible hit.
        requests = [Request((region_key, obj.session_uid), entry.model.centers, entry.model.radii, ids, model_view,
                            proj, width, height, perspective, scene_key, entry.version,
                            margin=viewport_look.occlusion_margin(obj, space))
                    for obj, _, entry, model_view, ids, _, _ in jobs]
        CACHE.occlusion.cull(requests)
        jobs = [job[:4] + (req.ids,) + job[5:] for job, req in zip(jobs, requests)]
        for job, req in zip(jobs, requests):
            job[1].occluded = req.occluded
            job[1].drawn_nodes = len(req.ids)
    for obj, stats, entry, model_view, node_ids, start, planes in jobs:
        if len(node_ids) == 0:  # entirely hidden: no pass at all (a frame for the panel, 0 nodes drawn)
            stats.frames += 1
            continue
        mesh_uid = obj.data.session_uid
        r = CACHE.renderer()
        gpu_model = r.model(mesh_uid, entry.version, entry.model, validated=True)  # model_entry validated it
        slot = (region_key, obj.session_uid)
        solid = space is not None and space.shading.type == 'SOLID'
        options = (viewport_look.view_options(obj, space, view, clipped=planes is not None) if solid
                   else options_for(obj))
        frame = r.render(gpu_model, model_view, proj, width, height, options, node_ids=node_ids,
                         slot=slot, crop=True, clip_planes=planes)
        stats.cached = bool(frame["cached"])
        r.composite_to_viewport(slot, depth_bias=viewport_look.depth_bias(obj, space),
                                mesh_edges=viewport_look.mesh_edges(obj, space))
        if obj.slim.show_support_spheres:
            draw_support_spheres(CACHE.sphere_batches, mesh_uid, entry.version, entry.model, node_ids,
                                 model_view, proj)
        if not stats.cached:  # the panel's time is what drawing costs, not a composite
            stats.recent_ms.append((time.perf_counter() - start) * 1e3)
        stats.frames += 1
    if shown_before != [_shown(stats) for stats in out]:
        _redraw_stats_panels()
    return out


def _shown(stats: ObjectStats | None) -> tuple:
    """What the panels show of `stats`, but the time and whether the frame
    came from the cache (which change every frame or every idle redraw: the
    panel shows them as of its own next redraw)."""
    if stats is None:
        return ()
    return stats.nodes, stats.leaves, stats.drawn_nodes, stats.occluded, stats.error, stats.frames > 0


def _redraw_stats_panels() -> None:
    """The panels drawn before this frame show the last frame's counts:
    redraw them (not the 3D views' main regions, so this cannot loop)."""
    wm = bpy.context.window_manager
    for window in wm.windows if wm is not None else ():
        for area in window.screen.areas:
            if area.type == 'PROPERTIES':
                area.tag_redraw()
            elif area.type == 'VIEW_3D':
                for region in area.regions:
                    if region.type == 'UI':
                        region.tag_redraw()


def positive_near(view: np.ndarray, proj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blender's orthographic viewports clip from -far/2 to +far/2, behind
    the view point; the passes want 0 < near. Move the view point back along
    the view axis and compensate in the projection: projection @ view, and so
    every depth-buffer value, stays the same."""
    if proj[3, 3] == 0.0 or proj[2, 2] == 0.0:
        return view, proj
    near = (proj[2, 3] + 1.0) / proj[2, 2]
    far = (proj[2, 3] - 1.0) / proj[2, 2]
    if near > 0.0 or not far > near:
        return view, proj
    shift = 1e-3 * (far - near) - near
    back = np.eye(4)
    back[2, 3] = -shift
    return back @ view, proj @ np.linalg.inv(back)


def _box_in_view(mvp: np.ndarray, bound_box, planes=None) -> bool:
    """False when all 8 corners of the object's box lie outside one plane of
    the view volume or of the clipping region (`planes`, object space)."""
    corners = np.ones((8, 4))
    corners[:, :3] = np.array([tuple(c) for c in bound_box], dtype=np.float64)
    clip = corners @ mvp.T
    w = clip[:, 3:4]
    outside = np.concatenate([clip[:, :3] < -w, clip[:, :3] > w], axis=1)
    if planes is not None:
        outside = np.concatenate([outside, corners @ planes.T < 0], axis=1)
    return not np.any(np.all(outside, axis=0))
