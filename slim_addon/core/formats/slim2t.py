"""`.slim2t`, the binary format of the SLIM authors' public viewer.

    header   3 x int32  [degree (< 0: not oriented), ball count N, user value count U]
    N balls  (15 + U) x float32 each:
             centre x y z,
             10 quadric coefficients in unscaled local coordinates x - c,
                order xx yy zz xy yz zx x y z 1,
             support radius, parent id (1-based, -1 for a root),
             U user values (the first is the node's error, used for LOD)

Balls are written level by level, always with header degree +-2 (the
authors' viewer, kanait/slimviewGPU's SlimTreeIO.hxx, reads nothing else):
linear nodes are quadrics with zero quadratic terms, cubic nodes are refused
(model/degree_reduction.py replaces them by quadrics first, on request).
Files with header +-1 (older writers) still read.  On import the
coefficients become radius-scaled (times r^deg, polynomial.scale_factors) in
our monomial order and each node gets the lowest degree that represents it
exactly: 1 when its quadratic part is exactly zero, else 2.
docs/FORMAT.md is the specification.
"""

from __future__ import annotations

import struct

import numpy as np

from ..errors import SlimInputError, SlimValidationError, decode_guarded, format_error
from ..model import SlimModel
from ..model.polynomial import N_MONOMIALS, scale_factors

HEADER = struct.Struct("<iii")
BALL_FIXED_FLOATS = 15
# Our monomial index of each of the file's 10 coefficients (xx yy zz xy yz zx x y z 1).
FILE_TO_OURS = np.array([4, 5, 6, 7, 8, 9, 1, 2, 3, 0])
# The header degree every written file carries: kanait/slimviewGPU's
# SlimTreeIO.hxx reads balls only when |degree| == 2 (QUADRATIC).
WRITTEN_DEGREE = 2
MAX_EXACT_ID = 2 ** 24  # float32 holds every integer up to here exactly
F32_MAX = float(np.finfo(np.float32).max)
# Centres rounded to float32 by more than this many support radii are worth
# a warning: the surface moves visibly against its neighbours' (docs/STABILITY.md).
CENTRE_ROUNDING_WARNING = 1e-3


# ------------------------------------------------------------------ reading
def decode(data: bytes, name: str = "<bytes>") -> SlimModel:
    """Parse .slim2t bytes; raises SlimFormatError '<name>: <what is wrong>'."""
    return decode_guarded(_decode, data, name, ".slim2t")


_fail = format_error


def _decode(buf: memoryview, name: str) -> SlimModel:
    size = len(buf)
    if size == 0:
        raise _fail(name, "empty file (0 bytes); not a .slim2t file")
    if size < HEADER.size:
        raise _fail(name, f"truncated header: file is {size} bytes, the header alone is {HEADER.size}")
    degree, n, n_user = HEADER.unpack_from(buf, 0)
    if abs(degree) not in (1, 2):
        raise _fail(name, f"bad degree {degree} in header (must be +-1 or +-2: .slim2t holds "
                          f"linear and quadric nodes)")
    if n < 0 or n_user < 0:
        raise _fail(name, f"negative count in header: {n} balls, {n_user} user values")
    per_ball = BALL_FIXED_FLOATS + n_user
    body = size - HEADER.size
    # Python ints: no overflow, and nothing is allocated before this check.
    if n * per_ball * 4 != body:
        raise _fail(name, f"count/size mismatch: header says {n} balls x {per_ball} float32 = "
                          f"{n * per_ball * 4} bytes, the file has {body} bytes after the header")
    rows = np.frombuffer(buf, dtype="<f4", count=n * per_ball, offset=HEADER.size).reshape(n, per_ball)
    if not np.all(np.isfinite(rows)):
        ball, col = (int(v) for v in np.argwhere(~np.isfinite(rows))[0])
        raise _fail(name, f"ball {ball + 1}: value {col} ({_column_name(col)}) is not finite")

    centers = rows[:, 0:3].astype(np.float64)
    file_coeffs = rows[:, 3:13].astype(np.float64)
    radii = rows[:, 13].astype(np.float64)
    parent_ids = rows[:, 14].astype(np.float64)
    errors = rows[:, 15].astype(np.float64) if n_user else np.zeros(n)

    bad = np.flatnonzero(radii <= 0)
    if bad.size:
        raise _fail(name, f"ball {bad[0] + 1}: radius must be > 0, got {radii[bad[0]]!r}")
    bad = np.flatnonzero((parent_ids != np.round(parent_ids))
                         | ((parent_ids != -1) & ((parent_ids < 1) | (parent_ids > n))))
    if bad.size:
        raise _fail(name, f"ball {bad[0] + 1}: parent id {parent_ids[bad[0]]!r} is out of range "
                          f"(1..{n}, or -1 for a root)")
    parents = np.where(parent_ids < 0, -1, parent_ids - 1).astype(np.int64)

    quadratic = np.any(file_coeffs[:, 0:6] != 0, axis=1)
    if abs(degree) == 1 and quadratic.any():
        raise _fail(name, f"ball {np.flatnonzero(quadratic)[0] + 1} has quadratic terms but the "
                          f"header says degree 1")
    degrees = np.where(quadratic, 2, 1).astype(np.int8)
    coeffs = np.zeros((n, N_MONOMIALS))
    coeffs[:, FILE_TO_OURS] = file_coeffs
    coeffs *= scale_factors(radii)

    metadata = {"source": {"format": "slim2t", "user_values": n_user}}
    model = SlimModel(centers, radii, degrees, coeffs, parents, errors, degree > 0, metadata)
    try:
        model.validate()
    except SlimValidationError as exc:
        raise _fail(name, f"invalid model: {exc} (node numbers are 0-based ball indices)") from None
    return model


def _column_name(col: int) -> str:
    names = ["centre x", "centre y", "centre z", "xx", "yy", "zz", "xy", "yz", "zx", "x", "y", "z",
             "1", "radius", "parent id"]
    return names[col] if col < len(names) else f"user value {col - len(names) + 1}"


# ------------------------------------------------------------------ writing
def level_order(model: SlimModel) -> np.ndarray:
    """Node ids sorted by level (stable), the order .slim2t files use."""
    return np.argsort(model.levels, kind="stable")


def centre_rounding(model: SlimModel) -> tuple[float, int]:
    """How far float32 moves the worst node's centre, in its support radii,
    and that node's id ((0.0, -1) for an empty model)."""
    if model.node_count == 0:
        return 0.0, -1
    moved = np.linalg.norm(model.centers.astype(np.float32).astype(np.float64) - model.centers, axis=1)
    ratio = moved / model.radii
    worst = int(np.argmax(ratio))
    return float(ratio[worst]), worst


def precision_warnings(model: SlimModel) -> list[str]:
    """What writing `model` as .slim2t loses beyond its documented limits
    (degree <= 2, no metadata): node colours (the format has none) and
    float32 centres far from the origin."""
    out = []
    if model.colors is not None:
        out.append(f".slim2t has no colours: the {model.node_count} node colours are not written; "
                   "keep .slim to keep them")
    ratio, node = centre_rounding(model)
    if ratio <= CENTRE_ROUNDING_WARNING:
        return out
    where = float(np.linalg.norm(model.centers[node]))
    return out + [f".slim2t stores centres as float32: they move by up to {ratio:.2g} support radii (node {node}, "
            f"{where:.3g} units from the origin); keep .slim (float64) or move the model nearer the origin"]


def encode(model: SlimModel) -> bytes:
    """The .slim2t bytes of a model of degree <= 2 (validated first), header
    degree +-2 whatever the nodes' degrees.  Keeps one user value, the node's
    error; metadata has no place in the format."""
    model.validate()
    n = model.node_count
    cubic = np.flatnonzero(model.degrees > 2)
    if cubic.size:
        raise SlimInputError(
            f"node {cubic[0]} is cubic (degree 3; {cubic.size} of {n} nodes are): .slim2t and the authors' "
            f"viewer hold only quadrics. Export with 'Reduce Cubics' (CLI: --reduce-cubics) to replace each "
            f"by its best quadric, refit with max degree 2 (--max-degree 2), or save as .slim")
    if n >= MAX_EXACT_ID:
        raise SlimInputError(f"{n} nodes is too many for .slim2t: its float32 parent ids are exact "
                             f"only below {MAX_EXACT_ID}")
    order = level_order(model)
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    parents = model.parents[order]
    parent_ids = np.where(parents < 0, -1, rank[np.clip(parents, 0, None)] + 1)

    radii = model.radii[order]
    unscaled = model.coeffs[order] / scale_factors(radii)
    rows = np.empty((n, BALL_FIXED_FLOATS + 1), dtype=np.float64)
    rows[:, 0:3] = model.centers[order]
    rows[:, 3:13] = unscaled[:, FILE_TO_OURS]
    rows[:, 13] = radii
    rows[:, 14] = parent_ids
    rows[:, 15] = model.errors[order]
    too_big = np.abs(rows) > F32_MAX
    if too_big.any():
        ball, col = (int(v) for v in np.argwhere(too_big)[0])
        raise SlimInputError(f"node {int(order[ball])}: {_column_name(col)} = {rows[ball, col]!r} "
                             f"overflows the float32 of .slim2t")
    stored = rows.astype("<f4")
    tiny = np.flatnonzero(stored[:, 13] <= 0)
    if tiny.size:
        raise SlimInputError(f"node {int(order[tiny[0]])}: radius {radii[tiny[0]]!r} underflows the "
                             f"float32 of .slim2t")
    # Always 2: the viewer's reader loads only quadric files (its linear and
    # cubic branches are compiled out), and a linear node is a quadric with
    # zero quadratic terms, which `coeffs` already holds past degree 1.
    header = HEADER.pack(WRITTEN_DEGREE if model.oriented else -WRITTEN_DEGREE, n, 1)
    return header + stored.tobytes()
