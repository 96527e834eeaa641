"""The native `.slim` file: a checksummed JSON header plus float64 arrays.

Layout (all little-endian; docs/FORMAT.md is the specification):

    offset 0   8 bytes  magic b"SLIMSURF"
    offset 8   uint32   major format version (1)
    offset 12  uint32   header length H in bytes
    offset 16  uint32   CRC-32 of the header bytes
    offset 20  uint32   CRC-32 of the payload bytes
    offset 24  H bytes  UTF-8 JSON header
               zero padding up to the next multiple of 8 = payload start
               payload: the arrays the header lists, 8-byte aligned

Version 1.1 adds the optional per-node "colors" array (linear RGB); a model
without colours is written as a 1.0 file, the same bytes as before.

The reader checks every size against the file length before it allocates
anything, so a header claiming 10**12 nodes fails at once, and it raises
only SlimFormatError, with a message that says what is wrong.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Any

import numpy as np

from ..errors import SlimFormatError, SlimValidationError, decode_guarded, format_error
from ..model import SlimModel
from ..model.polynomial import N_MONOMIALS

MAGIC = b"SLIMSURF"
MAJOR_VERSION = 1
MINOR_VERSION = 1  # 1.1 added the optional "colors" array; a file without it is written as 1.0
PRELUDE = struct.Struct("<8sIIII")  # magic, major, header length, header crc, payload crc
ALIGN = 8

# Every array a version-1 file must hold: name -> (dtype, trailing shape).
ARRAY_SPECS: dict[str, tuple[str, tuple[int, ...]]] = {
    "centers": ("<f8", (3,)),
    "radii": ("<f8", ()),
    "degrees": ("|i1", ()),
    "coeffs": ("<f8", (N_MONOMIALS,)),
    "parents": ("<i8", ()),
    "errors": ("<f8", ()),
}
# Optional arrays, by the minor version that added them: written only when
# the model has them (a model without colours gives the 1.0 file, byte for
# byte), checked like the required ones when present.
OPTIONAL_SPECS: dict[str, tuple[str, tuple[int, ...]]] = {
    "colors": ("<f8", (3,)),  # 1.1: linear RGB in [0, 1] per node
}
OPTIONAL_MINOR = {"colors": 1}
# Metadata keys that live at the top level of the header instead of inside
# "metadata" (so other readers find them without digging).
TOP_LEVEL_METADATA = ("units", "source", "fit")
DEFAULT_UNITS = "unknown"


def _align(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


# ------------------------------------------------------------------ writing
def pack(header: dict[str, Any], payload: bytes, major: int = MAJOR_VERSION) -> bytes:
    """Prelude + header + padding + payload, with both checksums.  Exposed so
    tests can build deliberately broken files that still checksum right."""
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), allow_nan=False,
                      default=_json_default).encode("utf-8")
    start = _align(PRELUDE.size + len(text))
    prelude = PRELUDE.pack(MAGIC, major, len(text), zlib.crc32(text), zlib.crc32(payload))
    return prelude + text + b"\0" * (start - PRELUDE.size - len(text)) + payload


def encode(model: SlimModel) -> bytes:
    """The .slim bytes of a model (validated first)."""
    model.validate()
    n = model.node_count
    arrays = {
        "centers": model.centers, "radii": model.radii, "degrees": model.degrees,
        "coeffs": model.coeffs, "parents": model.parents, "errors": model.errors,
    }
    specs = dict(ARRAY_SPECS)
    minor = 0
    for name, spec in OPTIONAL_SPECS.items():
        if getattr(model, name) is not None:
            arrays[name] = getattr(model, name)
            specs[name] = spec
            minor = max(minor, OPTIONAL_MINOR[name])
    entries, chunks, offset = [], [], 0
    for name, (dtype, tail) in specs.items():
        data = np.ascontiguousarray(arrays[name], dtype=np.dtype(dtype)).tobytes()
        entries.append({"name": name, "dtype": dtype, "shape": [n, *tail], "offset": offset, "nbytes": len(data)})
        padded = _align(len(data))
        chunks.append(data + b"\0" * (padded - len(data)))
        offset += padded
    payload = b"".join(chunks)

    meta = dict(model.metadata)
    top = {key: meta.pop(key) for key in TOP_LEVEL_METADATA if key in meta}
    header = {
        "format": "slim",
        "format_version": [MAJOR_VERSION, minor],
        "node_count": n,
        "oriented": bool(model.oriented),
        "units": str(top.pop("units", DEFAULT_UNITS)),
        **top,
        "error_stats": error_stats(model),
        "metadata": meta,
        "payload_bytes": len(payload),
        "arrays": entries,
    }
    try:
        return pack(header, payload)
    except (TypeError, ValueError) as exc:
        raise SlimFormatError(f"model metadata cannot be written as JSON: {exc}") from None


def error_stats(model: SlimModel) -> dict[str, Any]:
    """Summary of the per-node errors (leaves only: what is drawn)."""
    leaf_err = model.errors[model.is_leaf] if model.node_count else model.errors
    if leaf_err.size == 0:
        return {"leaf_count": 0, "max": 0.0, "mean": 0.0, "rms": 0.0}
    return {
        "leaf_count": int(leaf_err.size),
        "max": float(leaf_err.max()),
        "mean": float(leaf_err.mean()),
        "rms": float(np.sqrt(np.mean(leaf_err ** 2))),
    }


def _json_default(obj: Any) -> Any:
    # numpy scalars and small arrays in metadata become plain JSON.
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


# ------------------------------------------------------------------ reading
def decode(data: bytes, name: str = "<bytes>") -> SlimModel:
    """Parse .slim bytes; raises SlimFormatError '<name>: <what is wrong>'."""
    return decode_guarded(_decode, data, name, ".slim")


_fail = format_error


def _decode(buf: memoryview, name: str) -> SlimModel:
    size = len(buf)
    if size == 0:
        raise _fail(name, "empty file (0 bytes); not a .slim file")
    if size < PRELUDE.size:
        if bytes(buf[:len(MAGIC)]) != MAGIC[:min(size, len(MAGIC))]:
            raise _fail(name, "wrong magic: not a .slim file")
        raise _fail(name, f"truncated header: file is {size} bytes, the fixed prelude alone is {PRELUDE.size}")
    magic, major, header_len, header_crc, payload_crc = PRELUDE.unpack_from(buf, 0)
    if magic != MAGIC:
        raise _fail(name, f"wrong magic {magic!r}: not a .slim file (expected {MAGIC!r})")
    if major == 0:
        raise _fail(name, "invalid format version 0")
    if major > MAJOR_VERSION:
        raise _fail(name, f"unsupported format version {major}: this reader reads version "
                          f"{MAJOR_VERSION} files; update SLIM Surfaces to open it")
    if header_len > size - PRELUDE.size:
        raise _fail(name, f"truncated header: it claims {header_len} bytes but only "
                          f"{size - PRELUDE.size} follow the prelude")
    raw = bytes(buf[PRELUDE.size:PRELUDE.size + header_len])
    if zlib.crc32(raw) != header_crc:
        raise _fail(name, "header checksum mismatch: the header is corrupt")
    header = _parse_header(raw, name)
    start = _align(PRELUDE.size + header_len)

    n = _get_int(header, "node_count", name)
    payload_bytes = _get_int(header, "payload_bytes", name)
    if start + payload_bytes != size:
        what = "truncated arrays" if start + payload_bytes > size else "trailing bytes"
        raise _fail(name, f"{what}: header says the payload is {payload_bytes} bytes from offset "
                          f"{start}, but the file is {size} bytes")
    # Every array must fit the payload; checked (with Python ints) before
    # any allocation, which is what keeps a 10**12-node header harmless.
    min_bytes = n * sum(np.dtype(d).itemsize * math.prod(t) for d, t in ARRAY_SPECS.values())
    if min_bytes > payload_bytes:
        raise _fail(name, f"absurd node count {n}: its arrays need {min_bytes} bytes but the "
                          f"payload holds {payload_bytes}")
    payload = buf[start:]
    if zlib.crc32(payload) != payload_crc:
        raise _fail(name, "payload checksum mismatch: the array data is corrupt")

    arrays = _read_arrays(header, payload, n, name)
    oriented = header.get("oriented", True)
    if not isinstance(oriented, bool):
        raise _fail(name, f"header 'oriented' must be true or false, got {oriented!r}")
    metadata = header.get("metadata", {})
    if not isinstance(metadata, dict):
        raise _fail(name, "header 'metadata' must be a JSON object")
    metadata = dict(metadata)
    units = header.get("units", DEFAULT_UNITS)
    if not isinstance(units, str):
        raise _fail(name, f"header 'units' must be a string, got {units!r}")
    metadata["units"] = units
    for key in ("source", "fit"):
        if key in header:
            metadata[key] = header[key]
    model = SlimModel(arrays["centers"], arrays["radii"], arrays["degrees"], arrays["coeffs"],
                      arrays["parents"], arrays["errors"], oriented, metadata, arrays.get("colors"))
    try:
        model.validate()
    except SlimValidationError as exc:
        raise _fail(name, f"invalid model: {exc}") from None
    return model


def _parse_header(raw: bytes, name: str) -> dict[str, Any]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(name, f"header is not UTF-8 text (byte {exc.start})") from None

    def no_constants(token: str) -> Any:
        raise ValueError(f"non-finite number {token} in header")

    try:
        header = json.loads(text, parse_constant=no_constants)
    except (ValueError, RecursionError) as exc:
        raise _fail(name, f"header is not valid JSON: {exc}") from None
    if not isinstance(header, dict):
        raise _fail(name, "header JSON must be an object")
    version = header.get("format_version")
    if (not isinstance(version, list) or len(version) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in version)):
        raise _fail(name, f"header 'format_version' must be [major, minor], got {version!r}")
    if version[0] != MAJOR_VERSION:
        raise _fail(name, f"header 'format_version' {version} disagrees with the prelude's version "
                          f"{MAJOR_VERSION}")
    return header


def _get_int(header: dict, key: str, name: str) -> int:
    value = header.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise _fail(name, f"header '{key}' must be an integer, got {value!r}")
    if value < 0:
        raise _fail(name, f"negative count: header '{key}' = {value}")
    return value


def _read_arrays(header: dict, payload: memoryview, n: int, name: str) -> dict[str, np.ndarray]:
    entries = header.get("arrays")
    if not isinstance(entries, list):
        raise _fail(name, "header 'arrays' must be a list")
    found: dict[str, np.ndarray] = {}
    spans: list[tuple[int, int, str]] = []
    for entry in entries:
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise _fail(name, f"bad entry in header 'arrays': {entry!r:.80}")
        arr_name = entry["name"]
        spec = ARRAY_SPECS.get(arr_name) or OPTIONAL_SPECS.get(arr_name)
        if spec is None:
            continue  # added by a newer minor version: skipped on purpose
        if arr_name in found:
            raise _fail(name, f"array '{arr_name}' is listed twice")
        dtype, tail = spec
        if entry.get("dtype") != dtype:
            raise _fail(name, f"array '{arr_name}' has dtype {entry.get('dtype')!r}, expected {dtype!r}")
        shape = entry.get("shape")
        if shape != [n, *tail]:
            raise _fail(name, f"array '{arr_name}' has shape {shape!r}, expected {[n, *tail]} "
                              f"for {n} nodes")
        offset = entry.get("offset")
        if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0 or offset % ALIGN:
            raise _fail(name, f"array '{arr_name}' has a bad offset {offset!r} (must be a "
                              f"non-negative multiple of {ALIGN})")
        nbytes = n * np.dtype(dtype).itemsize * math.prod(tail)
        if entry.get("nbytes", nbytes) != nbytes:
            raise _fail(name, f"array '{arr_name}' claims {entry.get('nbytes')!r} bytes, its shape "
                              f"needs {nbytes}")
        if offset + nbytes > len(payload):
            raise _fail(name, f"truncated arrays: '{arr_name}' ends at payload byte {offset + nbytes}, "
                              f"the payload has {len(payload)}")
        spans.append((offset, offset + nbytes, arr_name))
        arr = np.frombuffer(payload, dtype=np.dtype(dtype), count=n * math.prod(tail), offset=offset)
        found[arr_name] = arr.reshape((n, *tail)).copy()
    missing = [k for k in ARRAY_SPECS if k not in found]
    if missing:
        raise _fail(name, f"missing arrays: {', '.join(missing)}")
    spans.sort()
    for (_, end, a), (begin, _, b) in zip(spans, spans[1:]):
        if begin < end:
            raise _fail(name, f"arrays '{a}' and '{b}' overlap")
    return found
