"""The offscreen targets of the GPU passes (gpu_renderer.py), by job.

- `Scratch`: what passes 1 and 2 write and pass 3 reads (t-hat, the pass-1
  depth, the blended sums), one set per region size, shared by every object
  and every frame of that size. Two 3D views of different sizes each keep
  theirs: alternate draws reallocate nothing.
- `FrameSlot`: one object's frame in one view (the slot key is the caller's,
  e.g. (region, object)): pass 3's outputs (colour, position + depth,
  normal + weight), the frame's uniform buffer and the key of what it
  holds, so a redraw with the same model, drawn set, matrices, options and
  size only composites (`SlimGpuRenderer.render` compares the key). Its
  textures cover the object's screen rectangle (`rect`, with some room to
  grow), not the region.

`TargetPool` owns both and frees a scratch set once no slot uses its size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Slot textures grow in steps of this many pixels a side, so an object that
# moves or turns a little keeps its textures (reallocating costs more than
# the few extra pixels, which no pass touches).
SLOT_GRANULE_PX = 64


@dataclass
class Scratch:
    width: int
    height: int
    t_hat: object
    depth: object
    sum_n: object
    sum_t: object
    fb_pass1: object
    fb_pass2: object
    fb_raster1: object = None  # a t-hat and depth of its own (raster_only pass 1)
    raster_textures: tuple = ()
    real_pass1_of: object = None  # the frame whose real pass-1 depth `depth` holds


@dataclass
class FrameSlot:
    """One object's last frame in one view (see the module docstring)."""

    cap_width: int = 0
    cap_height: int = 0
    color: object = None
    geom: object = None
    normal: object = None
    fb_pass3: object = None
    ubo: object = None
    key: object = None  # what the outputs hold; None: nothing valid
    owner: object = None
    width: int = 0  # the region's size
    height: int = 0
    rect: tuple = (0, 0, 0, 0)  # x, y (from the bottom left), width, height in region pixels
    anchor: object = None
    stats: dict = field(default_factory=dict)


def _texture(width: int, height: int, fmt: str):
    import gpu

    return gpu.types.GPUTexture((width, height), format=fmt)


def _grown(n: int, limit: int) -> int:
    return min(limit, -(-n // SLOT_GRANULE_PX) * SLOT_GRANULE_PX) if limit > n else n


class TargetPool:
    """Scratch sets by size and frame slots by key."""

    def __init__(self) -> None:
        self.scratch_sets: dict[tuple[int, int], Scratch] = {}
        self.slots: dict[object, FrameSlot] = {}

    def scratch(self, width: int, height: int) -> Scratch:
        s = self.scratch_sets.get((width, height))
        if s is not None:
            return s
        import gpu

        # One-channel targets where one float is enough: llvmpipe's cost per
        # fragment follows the bytes written and blended.
        t_hat, sum_t = _texture(width, height, "R32F"), _texture(width, height, "R32F")
        sum_n = _texture(width, height, "RGBA32F")
        depth = _texture(width, height, "DEPTH_COMPONENT32F")
        fb1 = gpu.types.GPUFrameBuffer(color_slots=(t_hat,), depth_slot=depth)
        fb2 = gpu.types.GPUFrameBuffer(color_slots=(sum_n, sum_t), depth_slot=depth)
        s = self.scratch_sets[(width, height)] = Scratch(width, height, t_hat, depth, sum_n, sum_t, fb1, fb2)
        return s

    def raster_pass1_target(self, s: Scratch):
        """A t-hat and a depth buffer of the raster limit's own, so its pass 1
        leaves the real pass 1's for its pass 2 and pass 3."""
        if s.fb_raster1 is None:
            import gpu

            # Held here: a framebuffer does not keep its textures alive.
            s.raster_textures = (_texture(s.width, s.height, "R32F"),
                                 _texture(s.width, s.height, "DEPTH_COMPONENT32F"))
            s.fb_raster1 = gpu.types.GPUFrameBuffer(color_slots=s.raster_textures[:1], depth_slot=s.raster_textures[1])
        return s.fb_raster1

    def slot(self, key, width: int, height: int, rect: tuple) -> FrameSlot:
        """The slot `key` with pass-3 targets holding at least `rect`."""
        slot = self.slots.get(key)
        if slot is None:
            slot = self.slots[key] = FrameSlot()
        slot.width, slot.height = width, height
        rw, rh = rect[2], rect[3]
        too_big = slot.cap_width * slot.cap_height > 4 * _grown(rw, width) * _grown(rh, height)
        if slot.fb_pass3 is None or rw > slot.cap_width or rh > slot.cap_height or too_big:
            import gpu

            cw, ch = _grown(rw, width), _grown(rh, height)
            slot.color, slot.geom, slot.normal = (_texture(cw, ch, "RGBA32F") for _ in range(3))
            slot.fb_pass3 = gpu.types.GPUFrameBuffer(color_slots=(slot.color, slot.geom, slot.normal))
            slot.cap_width, slot.cap_height = cw, ch
            slot.key = None
        self._prune_scratch()
        return slot

    def release(self, predicate) -> None:
        """Drop the slots whose key satisfies `predicate`, and the scratch
        sets no remaining slot's size needs."""
        for key in [k for k in self.slots if predicate(k)]:
            del self.slots[key]
        self._prune_scratch()

    def release_owner(self, owner) -> None:
        for key in [k for k, s in self.slots.items() if s.owner == owner]:
            del self.slots[key]
        self._prune_scratch()

    def _prune_scratch(self) -> None:
        sizes = {(s.width, s.height) for s in self.slots.values()}
        for size in [size for size in self.scratch_sets if size not in sizes]:
            del self.scratch_sets[size]

    def free(self) -> None:
        self.scratch_sets.clear()
        self.slots.clear()


def read_slot(out: FrameSlot, slot: int) -> np.ndarray:
    """(H, W, 4) float32 of pass-3 output `slot` over the whole frame, row 0
    at the top; 0 outside the frame's rectangle."""
    x, y, w, h = out.rect
    full = np.zeros((out.height, out.width, 4), dtype=np.float32)
    full[out.height - y - h:out.height - y, x:x + w] = read_rgba(out.fb_pass3, slot, w, h)
    return full


def screen_rect(geom, box_lo, box_hi, width: int, height: int, margin: int) -> tuple[int, int, int, int]:
    """The pixels (x, y from the bottom left, width, height) the model's
    support box (box_lo, box_hi relative to the anchor, as geom) covers, plus
    `margin` pixels a side: every node's quad lies in its
    support's projection, so inside. The whole frame when part of the box
    is behind the eye (its projection is then unbounded)."""
    lo, hi = box_lo, box_hi
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    clip = corners @ (geom.projection @ geom.model_view).T
    w = clip[:, 3]
    if not np.all(w > 0.0):
        return 0, 0, width, height
    ndc = clip[:, :2] / w[:, None]
    px = (ndc + 1.0) * 0.5 * np.array([width, height])
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - margin
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + margin
    x0, x1 = max(0, min(int(x0), width - 1)), max(1, min(int(x1), width))
    y0, y1 = max(0, min(int(y0), height - 1)), max(1, min(int(y1), height))
    return x0, y0, max(1, x1 - x0), max(1, y1 - y0)


def read_rgba(fb, slot: int, width: int, height: int) -> np.ndarray:
    """(H, W, 4) float32, row 0 at the top. The Buffer is flattened before
    numpy sees it: asarray of a multi-dimensional Buffer scrambles pixels."""
    buf = fb.read_color(0, 0, width, height, 4, slot, "FLOAT")
    buf.dimensions = width * height * 4
    img = np.array(buf, dtype=np.float32).reshape(height, width, 4)
    return img[::-1].copy()


def float_buffer(array: np.ndarray):
    import gpu

    flat = np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
    return gpu.types.Buffer("FLOAT", flat.size, flat)


def float_texture(array: np.ndarray, fmt: str):
    import gpu

    height, width = array.shape[:2]
    return gpu.types.GPUTexture((width, height), format=fmt, data=float_buffer(array))


def read_buffers(out: FrameSlot) -> dict:
    """A slot's frame as RENDERING.md's buffers, row 0 at the top."""
    color, geom, normal = (read_slot(out, i) for i in range(3))
    mask = color[..., 3] > 0.5
    position = np.where(mask[..., None], geom[..., :3].astype(np.float64) + out.anchor, 0.0)
    return {
        "mask": mask,
        "depth": np.where(mask, geom[..., 3], np.inf).astype(np.float32),
        "position": position.astype(np.float32),
        "normal": np.where(mask[..., None], normal[..., :3], 0.0).astype(np.float32),
        "color": np.where(mask[..., None], color, 0.0).astype(np.float32),
        "weight": normal[..., 3].astype(np.float32),
    }
