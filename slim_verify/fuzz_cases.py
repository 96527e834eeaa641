"""Malformed .slim and .slim2t files, for the reader tests and the fuzzer.

    slim_cases()   -> list[FuzzCase]   each a named broken .slim file
    slim2t_cases() -> list[FuzzCase]   each a named broken .slim2t file
    mutate(data, rng, fmt)             one random mutation of a valid file
    refresh_slim_checksums(data)       recompute both CRCs, so a mutation
                                       reaches the parser behind them

Every FuzzCase names what is wrong and a fragment its SlimFormatError
message must contain (lower case).  The broken .slim files are built from a
valid one by editing its JSON header or its array bytes and re-checksumming,
so each reaches the check it is meant for.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from slim_addon.core.formats import slim as format_slim, slim2t as format_slim2t
from slim_addon.core.model import SlimModel


@dataclass(frozen=True)
class FuzzCase:
    name: str
    fmt: str  # ".slim" or ".slim2t"
    data: bytes
    expect: str  # lower-case fragment of the error message


def small_model(n: int = 7) -> SlimModel:
    """A valid little forest: node 0 a root sphere, the rest its children
    (degrees 1, 2 and 3), deterministic."""
    rng = np.random.default_rng(7)
    centers = rng.uniform(-1, 1, (n, 3))
    radii = rng.uniform(0.3, 0.8, n)
    degrees = np.array([2] + [1 + i % 3 for i in range(1, n)], dtype=np.int8)
    coeffs = np.zeros((n, 20))
    coeffs[:, :4] = rng.normal(size=(n, 4))
    coeffs[degrees >= 2, 4:10] = rng.normal(size=(int(np.sum(degrees >= 2)), 6))
    coeffs[degrees == 3, 10:20] = 0.1 * rng.normal(size=(int(np.sum(degrees == 3)), 10))
    parents = np.array([-1] + [0] * (n - 1))
    model = SlimModel(centers, radii, degrees, coeffs, parents, rng.uniform(0, 0.01, n), True,
                      {"units": "mm", "note": "fuzz seed"})
    return model.validate()


def quadric_model(n: int = 7) -> SlimModel:
    """small_model without cubic nodes (what .slim2t can hold)."""
    m = small_model(n)
    m.degrees[m.degrees == 3] = 2
    m.coeffs[:, 10:] = 0
    return m.validate()


# -------------------------------------------------------------- .slim pieces
def split_slim(data: bytes) -> tuple[dict, bytes]:
    """(header dict, payload bytes) of a valid .slim file."""
    _, _, hlen, _, _ = format_slim.PRELUDE.unpack_from(data, 0)
    header = json.loads(data[format_slim.PRELUDE.size:format_slim.PRELUDE.size + hlen])
    start = format_slim._align(format_slim.PRELUDE.size + hlen)
    return header, data[start:]


def refresh_slim_checksums(data: bytes) -> bytes:
    """Recompute both CRCs of a (possibly mutated) .slim file whose prelude
    is still readable; otherwise return it unchanged."""
    if len(data) < format_slim.PRELUDE.size:
        return data
    magic, major, hlen, _, _ = format_slim.PRELUDE.unpack_from(data, 0)
    head_end = format_slim.PRELUDE.size + hlen
    if head_end > len(data):
        return data
    start = min(format_slim._align(head_end), len(data))
    header = data[format_slim.PRELUDE.size:head_end]
    payload = data[start:]
    prelude = format_slim.PRELUDE.pack(magic, major, hlen, zlib.crc32(header), zlib.crc32(payload))
    return prelude + data[format_slim.PRELUDE.size:]


def _array_entry(header: dict, name: str) -> dict:
    return next(e for e in header["arrays"] if e["name"] == name)


def _poke(header: dict, payload: bytes, name: str, index: int, value, dtype: str) -> bytes:
    """Payload with element `index` (flat) of array `name` set to value."""
    entry = _array_entry(header, name)
    size = np.dtype(dtype).itemsize
    at = entry["offset"] + index * size
    return payload[:at] + np.array([value], dtype=dtype).tobytes() + payload[at + size:]


def _raw_header_file(text: bytes, payload: bytes = b"") -> bytes:
    """A file whose header bytes are `text` verbatim (checksums right)."""
    start = format_slim._align(format_slim.PRELUDE.size + len(text))
    prelude = format_slim.PRELUDE.pack(format_slim.MAGIC, 1, len(text), zlib.crc32(text), zlib.crc32(payload))
    return prelude + text + b"\0" * (start - format_slim.PRELUDE.size - len(text)) + payload


def slim_cases() -> list[FuzzCase]:
    model = small_model()
    good = format_slim.encode(model)
    header, payload = split_slim(good)
    n = model.node_count
    cases: list[tuple[str, bytes, str]] = []

    def edited(change) -> bytes:
        h = json.loads(json.dumps(header))
        change(h)
        return format_slim.pack(h, payload)

    def poked(name, index, value, dtype) -> bytes:
        return format_slim.pack(header, _poke(header, payload, name, index, value, dtype))

    cases += [
        ("zero-length file", b"", "empty file"),
        ("truncated prelude", good[:13], "truncated header"),
        ("wrong magic", b"NOTASLIM" + good[8:], "wrong magic"),
        ("other file type", b"\x89PNG\r\n\x1a\n" + b"\0" * 40, "wrong magic"),
        ("unknown newer version", format_slim.pack(header, payload, major=2), "unsupported format version 2"),
        ("version zero", format_slim.pack(header, payload, major=0), "invalid format version"),
        ("header longer than file", good[:12] + struct.pack("<I", 1 << 30) + good[16:], "truncated header"),
        ("truncated header JSON", good[:format_slim.PRELUDE.size + 10], "truncated header"),
        ("header checksum mismatch", good[:30] + bytes([good[30] ^ 0x20]) + good[31:], "header checksum"),
        ("header not UTF-8", _raw_header_file(b'{"a": "\xff\xfe"}'), "not utf-8"),
        ("header JSON garbage", _raw_header_file(b"{this is not json"), "not valid json"),
        ("header JSON not an object", _raw_header_file(b"[1, 2, 3]"), "must be an object"),
        ("header NaN constant", _raw_header_file(json.dumps({**header, "node_count": float("nan")}).encode()),
         "non-finite"),
        ("header without version", edited(lambda h: h.pop("format_version")), "format_version"),
        ("header version disagrees", edited(lambda h: h.update(format_version=[3, 0])), "disagrees"),
        ("node count not an integer", edited(lambda h: h.update(node_count="7")), "must be an integer"),
        ("negative node count", edited(lambda h: h.update(node_count=-3)), "negative count"),
        ("absurd node count", edited(lambda h: h.update(node_count=10 ** 12)), "absurd node count"),
        ("payload size disagrees", edited(lambda h: h.update(payload_bytes=h["payload_bytes"] + 8)),
         "truncated arrays"),
        ("truncated arrays", good[:-40], "truncated arrays"),
        ("trailing bytes", good + b"\0" * 8, "trailing bytes"),
        ("payload checksum mismatch", good[:-5] + bytes([good[-5] ^ 1]) + good[-4:], "payload checksum"),
        ("missing array", edited(lambda h: h.update(arrays=[e for e in h["arrays"] if e["name"] != "radii"])),
         "missing arrays: radii"),
        ("array listed twice", edited(lambda h: h["arrays"].append(dict(h["arrays"][0]))), "listed twice"),
        ("wrong dtype", edited(lambda h: _array_entry(h, "radii").update(dtype="<f4")), "dtype"),
        ("wrong shape", edited(lambda h: _array_entry(h, "centers").update(shape=[n, 2])), "shape"),
        ("misaligned offset", edited(lambda h: _array_entry(h, "errors").update(offset=_array_entry(
            h, "errors")["offset"] + 3)), "bad offset"),
        ("array past payload end", edited(lambda h: _array_entry(h, "errors").update(
            offset=h["payload_bytes"])), "truncated arrays"),
        ("overlapping arrays", edited(lambda h: _array_entry(h, "errors").update(
            offset=_array_entry(h, "radii")["offset"])), "overlap"),
        ("bad nbytes", edited(lambda h: _array_entry(h, "radii").update(nbytes=3)), "claims"),
        ("arrays not a list", edited(lambda h: h.update(arrays={"centers": 0})), "must be a list"),
        ("oriented not a bool", edited(lambda h: h.update(oriented="yes")), "oriented"),
        ("metadata not an object", edited(lambda h: h.update(metadata=[1])), "metadata"),
        ("NaN centre", poked("centers", 4, np.nan, "<f8"), "not finite"),
        ("Inf coefficient", poked("coeffs", 3, np.inf, "<f8"), "not finite"),
        ("zero radius", poked("radii", 2, 0.0, "<f8"), "radii' must be > 0"),
        ("negative radius", poked("radii", 1, -0.5, "<f8"), "radii' must be > 0"),
        ("bad degree", poked("degrees", 3, 5, "|i1"), "degrees' must be 1, 2 or 3"),
        ("terms above the degree", poked("coeffs", 20 * 3 + 7, 1.0, "<f8"), "above degree"),
        ("parent out of range", poked("parents", 2, n + 5, "<i8"), "out of range"),
        ("parent below -1", poked("parents", 2, -7, "<i8"), "out of range"),
        ("parent is itself", poked("parents", 3, 3, "<i8"), "names the node itself"),
        ("negative error", poked("errors", 1, -1.0, "<f8"), "errors' must be >= 0"),
    ]
    # A two-node cycle: 0 -> 1 -> 0.
    cyc = _poke(header, _poke(header, payload, "parents", 0, 1, "<i8"), "parents", 1, 0, "<i8")
    cases.append(("parent cycle", format_slim.pack(header, cyc), "cycle"))
    return [FuzzCase(name, ".slim", data, expect) for name, data, expect in cases]


# ------------------------------------------------------------ .slim2t pieces
def slim2t_bytes(degree: int, rows: np.ndarray, user_values: int | None = None, count: int | None = None) -> bytes:
    """A .slim2t file from float rows (N, 15 + U), with optional lying header counts."""
    rows = np.asarray(rows, dtype="<f4")
    u = rows.shape[1] - 15 if user_values is None else user_values
    n = len(rows) if count is None else count
    return format_slim2t.HEADER.pack(degree, n, u) + rows.tobytes()


def slim2t_cases() -> list[FuzzCase]:
    good = format_slim2t.encode(quadric_model())
    degree, n, u = format_slim2t.HEADER.unpack_from(good, 0)
    rows = np.frombuffer(good, dtype="<f4", offset=12).reshape(n, 15 + u).copy()

    def with_value(ball, col, value, header_degree=degree) -> bytes:
        r = rows.copy()
        r[ball, col] = value
        return slim2t_bytes(header_degree, r)

    linear = rows.copy()
    linear[:, 3:9] = 0  # all quadratic parts zero: a valid degree-1 file
    no_surface = rows.copy()
    no_surface[2, 3:12] = 0  # only the constant left
    cases = [
        ("zero-length file", b"", "empty file"),
        ("truncated header", good[:8], "truncated header"),
        ("degree zero", slim2t_bytes(0, rows), "bad degree 0"),
        ("degree three", slim2t_bytes(3, rows), "bad degree 3"),
        ("huge degree", slim2t_bytes(-(2 ** 31), rows), "bad degree"),
        ("negative ball count", slim2t_bytes(degree, rows, count=-1), "negative count"),
        ("negative user values", slim2t_bytes(degree, rows[:, :15], user_values=-4), "negative count"),
        ("absurd ball count", slim2t_bytes(degree, rows, count=2 ** 31 - 1), "count/size mismatch"),
        ("absurd user values", slim2t_bytes(degree, rows, user_values=2 ** 31 - 1), "count/size mismatch"),
        ("truncated balls", good[:-6], "count/size mismatch"),
        ("extra bytes", good + b"\0\0\0\0", "count/size mismatch"),
        ("header only, balls missing", good[:12], "count/size mismatch"),
        ("NaN centre", with_value(1, 0, np.nan), "not finite"),
        ("Inf coefficient", with_value(2, 5, np.inf), "not finite"),
        ("NaN user value", with_value(0, 15, np.nan), "user value 1"),
        ("zero radius", with_value(3, 13, 0.0), "radius must be > 0"),
        ("negative radius", with_value(3, 13, -1.0), "radius must be > 0"),
        ("parent past the end", with_value(2, 14, n + 1), "out of range"),
        ("parent zero", with_value(2, 14, 0.0), "out of range"),
        ("fractional parent", with_value(2, 14, 1.5), "out of range"),
        ("parent below -1", with_value(2, 14, -2.0), "out of range"),
        ("parent is itself", with_value(2, 14, 3.0), "names the node itself"),
        ("quadratic terms in a degree-1 file", slim2t_bytes(1, rows), "header says degree 1"),
        ("no surface", slim2t_bytes(degree, no_surface), "no non-constant term"),
        ("negative error", with_value(1, 15, -0.25), "errors' must be >= 0"),
    ]
    cyc = rows.copy()
    cyc[0, 14], cyc[1, 14] = 2.0, 1.0  # ball 1 -> ball 2 -> ball 1
    cases.append(("parent cycle", slim2t_bytes(degree, cyc), "cycle"))
    assert format_slim2t.decode(slim2t_bytes(1, linear)).degrees.max() == 1  # the edits above are minimal
    return [FuzzCase(name, ".slim2t", data, expect) for name, data, expect in cases]


# ---------------------------------------------------------------- mutation
INTERESTING_INT32 = (0, 1, -1, 2, 7, 255, 2 ** 16, 2 ** 24 + 1, 2 ** 31 - 1, -(2 ** 31), 10 ** 9)


def mutate(data: bytes, rng: np.random.Generator, fmt: str = ".slim") -> bytes:
    """One random structural mutation: bit flips, byte overwrites, cuts,
    insertions, duplicated or deleted runs, interesting int32 values at
    aligned offsets.  For .slim, half the mutations get fresh checksums so
    they test the parser rather than only the CRC."""
    buf = bytearray(data)
    kind = int(rng.integers(7))
    if not buf:
        return bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
    at = int(rng.integers(len(buf)))
    if kind == 0:  # flip 1-8 bits
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(len(buf)))
            buf[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # overwrite a run with random bytes
        run = int(rng.integers(1, 17))
        buf[at:at + run] = bytes(rng.integers(0, 256, run, dtype=np.uint8))
    elif kind == 2:  # truncate
        del buf[at:]
    elif kind == 3:  # insert random bytes
        buf[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 33)), dtype=np.uint8))
    elif kind == 4:  # delete a run
        del buf[at:at + int(rng.integers(1, 65))]
    elif kind == 5:  # duplicate a run
        run = bytes(buf[at:at + int(rng.integers(1, 65))])
        buf[at:at] = run
    else:  # an interesting int32 at an aligned offset (counts, sizes, ids)
        at -= at % 4
        value = INTERESTING_INT32[int(rng.integers(len(INTERESTING_INT32)))]
        buf[at:at + 4] = struct.pack("<i", value)[: len(buf) - at]
    out = bytes(buf)
    if fmt == ".slim" and rng.random() < 0.5:
        out = refresh_slim_checksums(out)
    return out


def header_text_mutations(data: bytes) -> list[bytes]:
    """Deterministic edits of every value in a .slim header (each number
    replaced by edge cases), re-checksummed: reaches every header check."""
    header, payload = split_slim(data)
    out = []
    for value in (-1, 0, 1, 2 ** 31, 2 ** 63, 10 ** 30, 0.5, "x", None, [], {}):
        for key in ("node_count", "payload_bytes", "format_version", "oriented", "arrays", "metadata", "units"):
            h = dict(header)
            h[key] = value
            out.append(format_slim.pack(h, payload))
        for i in range(len(header["arrays"])):
            for field in ("offset", "nbytes", "shape", "dtype", "name"):
                h = json.loads(json.dumps(header))
                h["arrays"][i][field] = value
                out.append(format_slim.pack(h, payload))
    return out
