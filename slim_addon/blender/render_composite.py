"""Render Preview of the whole scene: the scene's other objects rendered by
Workbench, the SLIM objects by the GPU passes, composited by depth.

Workbench renders the scene camera's view with the SLIM objects hidden
(their render meshes would otherwise be in it) into an uncompressed,
float32 multilayer OpenEXR with the Z pass, read here with numpy (no
OpenEXR module in Blender's Python). Blender's Z pass is the planar depth
along the camera axis (Workbench and EEVEE write view-space depth; Cycles'
`camera_z_depth` is the same), 1e10 on the background; the GPU passes'
window depth is turned into the same planar depth through the camera's
projection, and per pixel the nearer one wins. The scene's linear colours
go through the sRGB transfer curve to match the preview's display colours.
Main thread only; the scene's settings and the objects' render visibility
are restored afterwards whatever happens.
"""

from __future__ import annotations

import os
import struct
import tempfile

import bpy
import numpy as np

from ..core.errors import SlimError
from . import datablock, render_geometry

_PIXEL_TYPES = {1: np.float16, 2: np.float32, 0: np.uint32}


def _attributes(blob: bytes, pos: int) -> tuple[dict, int]:
    """One OpenEXR header (name -> raw value) from `pos`; the position after it."""
    header = {}
    while blob[pos] != 0:
        end = blob.index(b"\0", pos)
        end_type = blob.index(b"\0", end + 1)
        size = struct.unpack_from("<i", blob, end_type + 1)[0]
        header[blob[pos:end].decode()] = blob[end_type + 5:end_type + 5 + size]
        pos = end_type + 5 + size
    return header, pos + 1


def _channels(raw: bytes) -> list:
    out, i = [], 0
    while raw[i] != 0:
        end = raw.index(b"\0", i)
        kind = struct.unpack_from("<i", raw, end + 1)[0]
        if kind not in _PIXEL_TYPES:
            raise SlimError(f"OpenEXR channel type {kind} is not read here")
        out.append((raw[i:end].decode(), np.dtype(_PIXEL_TYPES[kind]).newbyteorder("<")))
        i = end + 1 + 16
    return out


def read_exr(path: str) -> dict[str, np.ndarray]:
    """Channels of an uncompressed scanline OpenEXR file, single- or
    multi-part (Blender 5.0 writes multilayer files as one part per pass):
    name -> (H, W) float32, row 0 at the top. Raises SlimError on anything
    else (tiles, compression, deep data)."""
    with open(path, "rb") as fh:
        blob = fh.read()
    if blob[:4] != b"\x76\x2f\x31\x01":
        raise SlimError(f"{path} is not an OpenEXR file")
    flags = struct.unpack_from("<I", blob, 4)[0]
    multipart = bool(flags & 0x1000)
    if flags & 0xA00:  # single-part tiled, deep data
        raise SlimError(f"{path}: tiled or deep OpenEXR is not read here")
    parts, pos = [], 8
    while True:
        header, pos = _attributes(blob, pos)
        parts.append(header)
        if not multipart or blob[pos] == 0:
            pos += 1 if multipart else 0
            break
    layouts = []
    for header in parts:
        if header.get("compression", b"\0")[0] != 0:
            raise SlimError(f"{path}: compressed OpenEXR is not read here (write it with codec NONE)")
        if header.get("type", b"scanlineimage") != b"scanlineimage":
            raise SlimError(f"{path}: OpenEXR part type {header['type']!r} is not read here")
        x0, y0, x1, y1 = struct.unpack("<4i", header["dataWindow"])
        layouts.append((x1 - x0 + 1, y1 - y0 + 1, y0, _channels(header["channels"])))
    out, chunks = {}, []
    for width, height, _y0, channels in layouts:
        chunks.append(np.frombuffer(blob, dtype="<u8", count=height, offset=pos))
        pos += 8 * height
        for name, _ in channels:
            out[name] = np.empty((height, width), dtype=np.float32)
    for index, offsets in enumerate(chunks):
        width, height, y0, channels = layouts[index]
        line = sum(width * kind.itemsize for _, kind in channels)
        for offset in offsets:
            at = int(offset) + (4 if multipart else 0)
            y, size = struct.unpack_from("<ii", blob, at)
            if size != line:
                raise SlimError(f"{path}: unexpected scanline size {size} (expected {line})")
            at += 8
            for name, kind in channels:
                out[name][y - y0] = np.frombuffer(blob, dtype=kind, count=width, offset=at)
                at += width * kind.itemsize
    return out


def planar_depth(window_depth: np.ndarray, projection: np.ndarray) -> np.ndarray:
    """Window depth in [0, 1] (OpenGL, `projection` the clip matrix) -> the
    distance along the view axis; inf where nothing was drawn (depth 1)."""
    ndc = 2.0 * window_depth.astype(np.float64) - 1.0
    a, b = projection[2, 2], projection[2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        if projection[3, 3] == 0.0:  # perspective: ndc = (a z + b) / -z, view z < 0 in front
            depth = b / (ndc + a)
        else:  # orthographic: ndc = a z + b
            depth = (b - ndc) / a
    depth[window_depth >= 1.0] = np.inf
    return depth


def render_others(context, width: int, height: int, border=None) -> tuple[np.ndarray, np.ndarray]:
    """(linear RGBA (H, W, 4), planar depth (H, W), inf on the background)
    of the scene camera's view of everything but the SLIM objects.
    `border`: the scene's render region (scene.render_border), which
    Workbench honours: a cropped render comes back in its place in the
    full frame."""
    scene = context.scene
    render, settings = scene.render, scene.render.image_settings
    layer = context.view_layer
    slim = [o for o in scene.objects if datablock.is_slim_object(o) and not o.hide_render]
    has_media = hasattr(settings, "media_type")  # Blender 5.0: multilayer is a media type
    saved = (render.engine, render.filepath, render.use_file_extension, render.film_transparent,
             settings.media_type if has_media else None, settings.file_format, settings.color_depth,
             settings.exr_codec, layer.use_pass_z)
    tmp = tempfile.mkdtemp(prefix="slim-scene-")
    path = os.path.join(tmp, "scene.exr")
    try:
        for obj in slim:
            obj.hide_render = True
        render.engine = 'BLENDER_WORKBENCH'
        render.film_transparent = True
        if has_media:
            settings.media_type = 'MULTI_LAYER_IMAGE'
        settings.file_format = 'OPEN_EXR_MULTILAYER'
        settings.color_depth = '32'
        settings.exr_codec = 'NONE'
        layer.use_pass_z = True
        render.filepath = path
        render.use_file_extension = False
        with render_geometry.suspended():
            bpy.ops.render.render(write_still=True, layer=layer.name)
        channels = read_exr(path)
    finally:
        for obj in slim:
            obj.hide_render = False
        render.engine, render.filepath, render.use_file_extension, render.film_transparent = saved[:4]
        if has_media:
            settings.media_type = saved[4]
        settings.file_format, settings.color_depth, settings.exr_codec, layer.use_pass_z = saved[5:]
        for name in os.listdir(tmp):
            os.remove(os.path.join(tmp, name))
        os.rmdir(tmp)
    prefix = next((n[:-len("Combined.R")] for n in channels if n.endswith("Combined.R")), None)
    depth_name = next((n for n in channels if n.endswith("Depth.Z")), None)
    if prefix is None or depth_name is None:
        raise SlimError(f"the scene render has no colour or depth pass (channels: {sorted(channels)})")
    rgba = np.stack([channels[prefix + f"Combined.{c}"] for c in "RGBA"], axis=-1)
    depth = channels[depth_name].astype(np.float64)
    if border is not None and rgba.shape[:2] == (border[3] - border[1], border[2] - border[0]) \
            and rgba.shape[:2] != (height, width):
        rgba, depth = _uncrop(rgba, border, width, height, 0.0), _uncrop(depth, border, width, height, np.inf)
    if rgba.shape[:2] != (height, width):
        raise SlimError(f"the scene render is {rgba.shape[1]}x{rgba.shape[0]}, expected {width}x{height}")
    depth[(depth >= 1e9) | (rgba[..., 3] <= 0.0)] = np.inf
    return rgba, depth


def _uncrop(part: np.ndarray, border, width: int, height: int, fill) -> np.ndarray:
    """A render cropped to `border` (row 0 at the top) in its place in the frame."""
    x0, y0, x1, y1 = border
    out = np.full((height, width) + part.shape[2:], fill, dtype=part.dtype)
    out[height - y1:height - y0, x0:x1] = part
    return out


def composite(slim_rgba, slim_depth, scene_rgba, scene_depth, background) -> np.ndarray:
    """Per pixel the nearer of the two (premultiplied colours over the
    background); `scene_rgba` already in display colours."""
    front = slim_depth <= scene_depth
    near = np.where(front[..., None], slim_rgba, scene_rgba)
    far = np.where(front[..., None], scene_rgba, slim_rgba)
    a_n, a_f = near[..., 3:4], far[..., 3:4]
    colour = near[..., :3] * a_n + far[..., :3] * a_f * (1 - a_n)
    alpha = a_n + a_f * (1 - a_n)
    bg = np.asarray(background, dtype=np.float32)
    colour = colour + bg[:3] * bg[3] * (1 - alpha)
    alpha = alpha + bg[3] * (1 - alpha)
    out = np.concatenate([np.where(alpha > 0, colour / np.maximum(alpha, 1e-12), 0.0), alpha], axis=-1)
    return out.astype(np.float32)
