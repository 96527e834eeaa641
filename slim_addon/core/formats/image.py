"""PNG files in pure numpy + zlib: 8-bit grey, grey+alpha, RGB and RGBA.

write_png writes atomically (a temporary file in the same folder, then
os.replace).  read_png reads non-interlaced 8-bit files with any of the five
row filters: enough for what write_png writes and for ordinary PNGs.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np

from ..errors import SlimFormatError, SlimInputError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHANNELS_TO_COLOR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}
COLOR_TYPE_TO_CHANNELS = {v: k for k, v in CHANNELS_TO_COLOR_TYPE.items()}
MAX_SIDE = 1 << 16


def to_uint8(image) -> np.ndarray:
    """uint8 (H, W, C) from uint8 data or floats in [0, 1] (clipped,
    rounded); (H, W) becomes one channel."""
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in CHANNELS_TO_COLOR_TYPE:
        raise SlimInputError(f"an image must be (H, W) or (H, W, 1|2|3|4), got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1 or max(arr.shape[:2]) > MAX_SIDE:
        raise SlimInputError(f"image size {arr.shape[1]}x{arr.shape[0]} is outside 1..{MAX_SIDE}")
    if arr.dtype == np.uint8:
        return arr
    if np.issubdtype(arr.dtype, np.floating):
        return np.round(np.clip(np.nan_to_num(arr, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)
    raise SlimInputError(f"image data must be uint8 or float in [0, 1], got {arr.dtype}")


def encode_png(image) -> bytes:
    """The bytes of a PNG file (filter 'Up' on every row: smooth renders
    compress well and it costs one vectorized subtraction)."""
    data = to_uint8(image)
    height, width, channels = data.shape
    rows = data.reshape(height, width * channels)
    up = rows.copy()
    up[1:] -= rows[:-1]  # uint8 arithmetic wraps modulo 256, as PNG wants
    filtered = np.empty((height, width * channels + 1), dtype=np.uint8)
    filtered[:, 0] = 2
    filtered[0, 0] = 0
    filtered[:, 1:] = up
    filtered[0, 1:] = rows[0]
    header = struct.pack(">IIBBBBB", width, height, 8, CHANNELS_TO_COLOR_TYPE[channels], 0, 0, 0)
    return (PNG_SIGNATURE + _chunk(b"IHDR", header)
            + _chunk(b"IDAT", zlib.compress(filtered.tobytes(), 6)) + _chunk(b"IEND", b""))


def write_png(path, image) -> None:
    """Write image (see to_uint8) to path atomically."""
    blob = encode_png(image)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".png", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_png(path) -> np.ndarray:
    """uint8 (H, W, C) of an 8-bit, non-interlaced PNG (C = 1, 2, 3 or 4)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            blob = fh.read()
    except OSError as exc:
        raise SlimInputError(f"cannot read image {path}: {exc.strerror}") from None
    return decode_png(blob, path)


def decode_png(blob: bytes, name: str = "PNG data") -> np.ndarray:
    if not blob.startswith(PNG_SIGNATURE):
        raise SlimFormatError(f"{name}: not a PNG file (bad signature)")
    pos, header, idat = len(PNG_SIGNATURE), None, []
    while True:
        if pos + 8 > len(blob):
            raise SlimFormatError(f"{name}: truncated (no IEND chunk)")
        length, kind = struct.unpack(">I4s", blob[pos:pos + 8])
        if pos + 12 + length > len(blob):
            raise SlimFormatError(f"{name}: chunk {kind!r} runs past the end of the file")
        body = blob[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", blob[pos + 8 + length:pos + 12 + length])
        if zlib.crc32(kind + body) != crc:
            raise SlimFormatError(f"{name}: chunk {kind!r} has a bad CRC")
        pos += 12 + length
        if kind == b"IHDR":
            if length != 13:
                raise SlimFormatError(f"{name}: IHDR has length {length}, expected 13")
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise SlimFormatError(f"{name}: no IHDR chunk")
    width, height, depth, color_type, _, _, interlace = header
    if depth != 8 or color_type not in COLOR_TYPE_TO_CHANNELS:
        raise SlimFormatError(f"{name}: only 8-bit grey/RGB(A) PNGs are supported "
                              f"(bit depth {depth}, colour type {color_type})")
    if interlace != 0:
        raise SlimFormatError(f"{name}: interlaced PNGs are not supported")
    if not (1 <= width <= MAX_SIDE and 1 <= height <= MAX_SIDE):
        raise SlimFormatError(f"{name}: image size {width}x{height} is outside 1..{MAX_SIDE}")
    channels = COLOR_TYPE_TO_CHANNELS[color_type]
    stride = width * channels
    expected = height * (stride + 1)
    try:
        inflater = zlib.decompressobj()
        raw = inflater.decompress(b"".join(idat), expected + 1)
    except zlib.error as exc:
        raise SlimFormatError(f"{name}: corrupt image data ({exc})") from None
    if len(raw) != expected:
        raise SlimFormatError(f"{name}: image data has {len(raw)} bytes, expected {expected}")
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, stride + 1)
    return _unfilter(rows[:, 0], rows[:, 1:], channels, name).reshape(height, width, channels)


def _unfilter(filters: np.ndarray, data: np.ndarray, bpp: int, name: str) -> np.ndarray:
    if np.any(filters > 4):
        raise SlimFormatError(f"{name}: unknown row filter {int(filters.max())}")
    out = np.zeros(data.shape, dtype=np.uint8)
    prev = np.zeros(data.shape[1], dtype=np.uint8)
    for y, kind in enumerate(filters.tolist()):
        row = data[y]
        if kind == 0:
            cur = row
        elif kind == 1:  # Sub: running sum per channel, modulo 256
            cur = np.cumsum(row.reshape(-1, bpp), axis=0, dtype=np.uint64).astype(np.uint8).reshape(-1)
        elif kind == 2:  # Up
            cur = row + prev
        else:  # Average and Paeth depend on the pixel to the left
            cur = _unfilter_sequential(kind, row, prev, bpp)
        out[y] = cur
        prev = out[y]
    return out


def _unfilter_sequential(kind: int, row: np.ndarray, prev: np.ndarray, bpp: int) -> np.ndarray:
    cur = np.zeros(len(row), dtype=np.int64)
    raw, up = row.astype(np.int64), prev.astype(np.int64)
    for i in range(len(row)):
        left = cur[i - bpp] if i >= bpp else 0
        if kind == 3:
            pred = (left + up[i]) >> 1
        else:
            upleft = up[i - bpp] if i >= bpp else 0
            p = left + up[i] - upleft
            pa, pb, pc = abs(p - left), abs(p - up[i]), abs(p - upleft)
            pred = left if (pa <= pb and pa <= pc) else (up[i] if pb <= pc else upleft)
        cur[i] = (raw[i] + pred) & 0xFF
    return cur.astype(np.uint8)


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
