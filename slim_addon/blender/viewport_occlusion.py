"""Occlusion culling of the viewport's drawn nodes (core/render/occlusion.py).

Per frame, before any SLIM object is composited, the bound framebuffer's
depth (the scene Blender drew) is read once, over the union of the screen
rectangles of the nodes that could be hidden, into a max-depth pyramid;
each object's drawn set (its LOD cut) then loses the nodes entirely behind
it. The composite is the same pixel for pixel; an object with no node
left runs no GPU pass.

The result is kept per (region, object) slot while the object's view, its
cut and the caller's `scene_key` (the viewport: a serial bumped on every
depsgraph update, plus the view's shading settings) stay the same, so an
idle redraw reads no depth. Reading before any composite means SLIM
objects do not hide one another: what hides a node is the scene alone,
which is what `scene_key` stands for.

No bpy here: the bench's frame loop (bench/section_frames.py) runs the same
code on its own framebuffers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.render.occlusion import DepthPyramid, NodeSet, model_nodes, visible


@dataclass
class Request:
    """One object's drawn set to test this frame."""

    slot: object
    centers: np.ndarray  # (N, 3) model space, the model's nodes
    radii: np.ndarray
    node_ids: np.ndarray  # the cut (indices into centers)
    model_view: np.ndarray
    projection: np.ndarray
    width: int
    height: int
    perspective: bool
    scene_key: object = None  # None: never reuse the last result
    model_key: object = None  # the model's data version (centres and radii)
    margin: float = 0.0  # model units the supports grow by (the composite's depth bias)
    ids: np.ndarray | None = None  # out: the nodes that may show
    reused: bool = False  # out: from the slot's last result, no depth read for it
    nodes: NodeSet | None = field(default=None, repr=False)

    @property
    def occluded(self) -> int:
        return len(self.node_ids) - (len(self.ids) if self.ids is not None else len(self.node_ids))

    def key(self) -> tuple | None:
        if self.scene_key is None:
            return None
        return (self.scene_key, self.model_key, self.model_view.tobytes(), self.projection.tobytes(), self.width,
                self.height)


@dataclass
class _Kept:
    key: tuple
    node_ids: np.ndarray  # the cut it was computed for (held, compared by identity or content)
    ids: np.ndarray


class OcclusionCulling:
    """The last result per slot, and counters for tests and the bench."""

    def __init__(self) -> None:
        self.kept: dict = {}
        self.depth_reads = 0  # frames that read the depth buffer
        self.pixels_read = 0  # pixels of the last read
        self.read_ms = 0.0  # the last read (GPU read-back and pyramid)

    def release(self, predicate) -> None:
        for slot in [s for s in self.kept if predicate(s)]:
            del self.kept[slot]

    def free(self) -> None:
        self.kept.clear()

    def cull(self, requests: list[Request], read_depth=None) -> None:
        """Fill each request's `ids` (and `reused`). `read_depth(x0, y0, x1,
        y1)` returns the scene's window depth over that region rectangle
        (row 0 at the top; default: the bound framebuffer's); it is called
        at most once, only when some request cannot reuse its last result."""
        todo = []
        for req in requests:
            kept = self.kept.get(req.slot)
            key = req.key()
            if (key is not None and kept is not None and kept.key == key
                    and (kept.node_ids is req.node_ids or np.array_equal(kept.node_ids, req.node_ids))):
                req.ids, req.reused = kept.ids, True
                continue
            try:
                req.nodes = model_nodes(req.centers[req.node_ids], req.radii[req.node_ids] + req.margin, req.model_view,
                                        req.projection, req.width, req.height, req.perspective)
            except ValueError:  # a projection whose depth is not z's alone: nothing is culled
                req.ids = req.node_ids
                continue
            todo.append(req)
        rects = [req.nodes.rect for req in todo if req.nodes.rect is not None]
        pyramid = None
        if rects:
            start = time.perf_counter()
            x0, y0 = min(r[0] for r in rects), min(r[1] for r in rects)
            x1, y1 = max(r[2] for r in rects), max(r[3] for r in rects)
            depth = (read_depth or read_bound_depth(todo[0].height))(x0, y0, x1, y1)
            pyramid = None if depth is None else DepthPyramid(depth, origin=(x0, y0))
            self.depth_reads += 1
            self.pixels_read = (x1 - x0) * (y1 - y0)
            self.read_ms = (time.perf_counter() - start) * 1e3
        for req in todo:
            ids = req.node_ids if pyramid is None else req.node_ids[visible(pyramid, req.nodes)]
            if len(ids) == len(req.node_ids):
                ids = req.node_ids  # the cut itself: the renderer's index cache sees the same array
            else:
                ids.setflags(write=False)
            req.ids, req.nodes = ids, None
            key = req.key()
            if key is None:
                self.kept.pop(req.slot, None)
            else:
                self.kept[req.slot] = _Kept(key, req.node_ids, ids)


def read_bound_depth(region_height: int):
    """read_depth for OcclusionCulling.cull: the bound framebuffer's depth
    (its viewport the region, y from the bottom), row 0 at the top; None
    when it cannot be read (nothing is then culled)."""

    def read(x0: int, y0: int, x1: int, y1: int):
        import gpu

        w, h = x1 - x0, y1 - y0
        try:
            buf = gpu.state.active_framebuffer_get().read_depth(x0, region_height - y1, w, h)
        except Exception:  # noqa: BLE001 (no depth attachment, an API that differs): cull nothing
            return None
        buf.dimensions = w * h
        return np.frombuffer(buf, dtype=np.float32).reshape(h, w)[::-1]

    return read
