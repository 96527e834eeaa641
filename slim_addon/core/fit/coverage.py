"""Coverage: does a node's zero set stay on the data?  Deterministic seeds in
the unit ball are Newton-projected onto the zero set (or onto its rim curve
where the support's sphere cuts it), and every sample is checked against
the scan (scan_distance.py); a node's covered radius is the distance from
its centre to the nearest sample that is too far."""

from __future__ import annotations

import math

import numpy as np

from ..model.polynomial import coefficient_columns, evaluate_jet
from ..model.projection import project_local
from .constants import (
    COVERAGE_FACTOR,
    COVERAGE_REACH,
    COVERAGE_SEED_COUNTS,
    COVERAGE_SEED_SIZES,
    COVERAGE_SPACING,
    MEASURE_BATCH,
    OWN_CANDIDATES,
    OWN_PAIR_BATCH,
    RIM_MAX_STEP,
    RIM_RHO,
    RIM_SEEDS,
    RIM_SPACING,
    RIM_STEPS,
    SAMPLE_BATCH,
    SEED_INNER_RADIUS2,
    SEED_SHELL_RHO,
    ZERO_SET_MAX_STEP,
    ZERO_SET_MIN_GRADIENT,
    ZERO_SET_STEPS,
    ZERO_SET_TOLERANCE,
)
from .preparation import FitData
from .scan_distance import coverage_distance, ring_distance, slab_ratio


_SEEDS: dict[tuple[int, int, bool], np.ndarray] = {}


def coverage_seeds(count: int = 48, start: int = 1, shell_only: bool = False) -> np.ndarray:
    """Deterministic seeds in the unit ball: half spread through it (Halton
    2, 3, 5), half on a shell just inside the support (Fibonacci), since a
    zero set most often leaves the data near the support's boundary (shell
    seeds project onto the zero set mostly near the support's rim).
    shell_only: all on the shell."""
    key = (count, start, shell_only)
    if key in _SEEDS:
        return _SEEDS[key]
    inner = 0 if shell_only else count // 2
    pts = []
    i = start
    while len(pts) < inner:
        p = np.array([_halton(i, 2), _halton(i, 3), _halton(i, 5)]) * 2 - 1
        if p @ p < SEED_INNER_RADIUS2:
            pts.append(p)
        i += 1
    shell = count - inner
    k = np.arange(shell) + 0.5
    z = 1 - 2 * k / shell
    phi = k * math.pi * (3 - math.sqrt(5)) + start
    ring = np.sqrt(1 - z * z)
    outer = SEED_SHELL_RHO * np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)
    _SEEDS[key] = np.concatenate([np.array(pts).reshape(-1, 3), outer])
    return _SEEDS[key]


def _halton(i: int, base: int) -> float:
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def zero_set_samples(coeffs: np.ndarray, seeds: np.ndarray, steps: int = ZERO_SET_STEPS):
    """Newton-project seeds (S, 3) onto each node's zero set (local units;
    core/model/projection.py): returns u (B, S, 3) and ok (B, S) = converged
    inside the unit ball."""
    b, s = len(coeffs), len(seeds)
    start = np.broadcast_to(seeds, (b, s, 3)).reshape(-1, 3)
    u, ok = project_local(coeffs, start, owner=np.repeat(np.arange(b), s), tolerance=ZERO_SET_TOLERANCE,
                          steps=steps, max_step=ZERO_SET_MAX_STEP, support_radius=1.0,
                          min_gradient=ZERO_SET_MIN_GRADIENT)
    return u.reshape(b, s, 3), ok.reshape(b, s)


def zero_set_rim_samples(coeffs: np.ndarray, seeds: np.ndarray, rho: float | None = None, steps: int = RIM_STEPS):
    """Project seeds (S, 3) onto the curve where each node's zero set meets
    the sphere |u| = rho (RIM_RHO; local units), moving within the sphere
    (Newton on g along grad g's tangential part, back onto the sphere after
    each step; the plain projector cannot keep to a sphere): every seed
    lands on that rim curve, so S seeds sample it ~2 pi rho / S apart (a
    surface off the data is farthest from it there).  Returns u (B, S, 3)
    and ok (B, S)."""
    b = len(coeffs)
    rho = RIM_RHO if rho is None else rho
    on_sphere = seeds / np.linalg.norm(seeds, axis=1, keepdims=True) * rho
    u = np.broadcast_to(on_sphere, (b, len(seeds), 3)).copy()
    columns = [c[:, None] for c in coefficient_columns(coeffs)]
    for _ in range(steps):
        jet = evaluate_jet(columns, u)
        grad = jet.gradient
        tangent = grad - (np.einsum("bsi,bsi->bs", grad, u) / (rho * rho))[..., None] * u
        t2 = np.einsum("bsi,bsi->bs", tangent, tangent)
        scale = np.where(t2 > 1e-24, jet.value / np.where(t2 > 1e-24, t2, 1.0), 0.0)
        scale *= np.minimum(1.0, RIM_MAX_STEP / np.maximum(np.abs(scale) * np.sqrt(t2), 1e-300))
        u -= scale[..., None] * tangent
        u *= (rho / np.linalg.norm(u, axis=-1))[..., None]
    jet = evaluate_jet(columns, u)
    gn = np.sqrt(jet.gradient_norm2)
    ok = (gn > ZERO_SET_MIN_GRADIENT) & (np.abs(jet.value) <= ZERO_SET_TOLERANCE * gn)
    return u, ok


def uncovered_radius(data: FitData, centers, radii, coeffs, seeds=None, own=None, rim: bool = False,
                     exact=None) -> np.ndarray:
    """Per node: the distance (in radii, <= 1) from its centre to the nearest
    zero-set sample that lies too far from the scan; 1 where none does.
    Without explicit seeds, larger nodes get more (their zero set is larger
    against the same allowed distance).  `own` = (starts, ends, members):
    each node's points are members[starts[j]:ends[j]]; they settle most
    samples before any global search.  `rim`: sample only the zero set's
    rim curve (zero_set_rim_samples), about RIM_SPACING tolerances apart.
    `exact` (with `own`; (B,) bool, default all): nodes whose radius
    matters; the others only need to know whether it is below 1, so their
    search stops at the first sample found off the data (their result is
    then that sample's radius, < 1, not the least)."""
    out = np.ones(len(centers))
    if len(centers):
        size = radii / data.tol
        if rim:
            count = np.clip(2 * math.pi * size / RIM_SPACING, *RIM_SEEDS)
            bins = 2 ** np.ceil(np.log2(count)).astype(np.int64)
            groups = [(bins == m, coverage_seeds(int(m), shell_only=True)) for m in np.unique(bins)]
        elif seeds is None:
            klass = np.searchsorted(COVERAGE_SEED_SIZES, size, side="right")
            groups = [(klass == j, coverage_seeds(count)) for j, count in enumerate(COVERAGE_SEED_COUNTS)]
        else:
            groups = [(np.ones(len(centers), dtype=bool), seeds)]
        reach = COVERAGE_REACH * (COVERAGE_FACTOR * data.tol
                                  + COVERAGE_SPACING * float(np.percentile(data.spacing, 99)))
        wanted = None if exact is None or own is None else np.asarray(exact, dtype=bool)
        pending: list[tuple] = []
        held = 0
        for mask, sd in groups:
            for part in _sample_batches(data, centers, radii, coeffs, np.flatnonzero(mask), sd, own, rim):
                pending.append(part)
                held += len(part[0])
                if held >= MEASURE_BATCH:
                    _measure(data, pending, wanted, reach, out)
                    pending, held = [], 0
        _measure(data, pending, wanted, reach, out)
    return out


def _sample_batches(data: FitData, centers, radii, coeffs, sel, seeds, own, rim):
    """The nodes `sel` sharing one seed set, in batches of bounded size:
    their zero-set samples, those the node's own points (if given) do not
    settle yielded for measuring as (x (K, 3), radius in the node's
    support |u| (K,), node (K,), ratio so far (K,): own points' upper
    bound, 0 without them), node by node, each node's in seed order."""
    ns = len(seeds)
    step = max(1, SAMPLE_BATCH // ns)
    if own is not None:
        step = max(1, min(step, OWN_PAIR_BATCH // (ns * OWN_CANDIDATES)))
    for lo in range(0, sel.size, step):
        rows = sel[lo:lo + step]
        u, ok = (zero_set_rim_samples if rim else zero_set_samples)(coeffs[rows], seeds)
        x = centers[rows][:, None, :] + radii[rows][:, None, None] * u
        if own is not None:
            near, ratio = _near_own_points(data, x, ok, own[0][rows], own[1][rows], own[2])
            flat = np.flatnonzero((ok & ~near).ravel())
            ratio = ratio.reshape(-1)[flat]
        else:
            flat = np.flatnonzero(ok.ravel())
            ratio = np.zeros(flat.size)
        if flat.size:
            yield (np.take(x.reshape(-1, 3), flat, axis=0), np.linalg.norm(u.reshape(-1, 3)[flat], axis=1),
                   rows[flat // ns], ratio)


def _measure(data: FitData, pending: list, wanted, reach: float, out: np.ndarray) -> None:
    """Measure the gathered samples against the scan (one search for all:
    the searches' cost is much per call) and lower `out` (per node) to the
    radius of each sample off the data.  Nodes not `wanted` (only whether
    their radius is below 1 matters) first have their likeliest miss
    measured (the largest ratio so far); one off the data there settles
    them, and their other samples are not measured."""
    if not pending:
        return
    x, rho, node, ratio = (np.concatenate(col) for col in zip(*pending))
    ratio = ratio.copy()
    measure = np.ones(len(x), dtype=bool)
    if wanted is not None and not wanted[node].all():
        # Per node (samples are grouped by node) the one with the largest ratio.
        order = np.lexsort((-ratio, node))
        head = order[np.r_[True, node[order][1:] != node[order][:-1]]]
        probe = head[~wanted[node[head]]]
        d, allowed = coverage_distance(data, np.take(x, probe, axis=0), reach)
        ratio[probe] = d / allowed
        done = np.zeros(len(out), dtype=bool)
        done[node[probe[ratio[probe] > 1.0]]] = True
        measure[probe] = False
        skip = measure & done[node]
        ratio[skip] = 0.0  # not measured: only the probe's miss counts
        measure &= ~skip
    rows = np.flatnonzero(measure)
    if rows.size:
        d, allowed = coverage_distance(data, np.take(x, rows, axis=0), reach)
        ratio[rows] = d / allowed
    bad = np.flatnonzero(ratio > 1.0)
    if bad.size:
        np.minimum.at(out, node[bad], rho[bad])


def _near_own_points(data: FitData, x, ok, first, last, members) -> np.ndarray:
    """(B, S) samples within the allowance of the scan near their node's own
    points (up to OWN_CANDIDATES of them, evenly picked): a cloud's slab
    test (cloud_ratio) against them all, a mesh's nearest own point, then
    its one-ring.  False means "not settled here".  Also the ratio of the
    distance found to the allowance (an upper bound)."""
    b, s, _ = x.shape
    counts = last - first
    m = int(min(OWN_CANDIDATES, max(int(counts.max()), 1)))
    col = np.arange(m)[None, :]
    used = np.minimum(counts, m)
    valid = col < used[:, None]
    pos = first[:, None] + np.floor(col * (counts / np.maximum(used, 1))[:, None]).astype(np.int64)
    pid = np.where(valid, members[np.where(valid, pos, first[:, None])], 0)
    pts = np.take(data.points, pid, axis=0)  # (B, m, 3)
    allowed = COVERAGE_FACTOR * data.tol
    if data.faces is not None:
        return _near_own_vertices(data, x, ok, pid, pts, valid, allowed)
    # |x|^2 + |p|^2 - 2 x.p, the cross terms by batched BLAS (the bulk of
    # this test); in place, since (B, S, m) temporaries are the largest here.
    d2 = np.einsum("bsi,bsi->bs", x, x)[:, :, None] + np.einsum("bmi,bmi->bm", pts, pts)[:, None, :]
    cross = np.matmul(x, pts.transpose(0, 2, 1))
    cross *= 2.0
    d2 -= cross
    del cross
    np.copyto(d2, np.inf, where=~valid[:, None, :])
    nrm = np.take(data.normals, pid, axis=0)
    off = np.matmul(x, nrm.transpose(0, 2, 1)) - np.einsum("bmi,bmi->bm", pts, nrm)[:, None, :]
    along = np.sqrt(np.maximum(np.where(valid[:, None, :], d2, 0.0) - off * off, 0.0))
    nearest = np.take_along_axis(pid, np.argmin(d2, axis=2), axis=1)  # (B, S)
    ratio = slab_ratio(data, off, along, data.spacing[nearest][..., None], pid[:, None, :])
    ratio = np.where(valid[:, None, :], ratio, np.inf).min(axis=-1)
    return ok & (ratio <= 1.0), ratio


def _near_own_vertices(data: FitData, x, ok, pid, pts, valid, allowed):
    """_near_own_points for a mesh: the nearest own vertex of each sample
    (by |p|^2 - 2 x.p, |x|^2 being the same for all of a sample's
    candidates: one (B, S, m) product and one pass over it), then that
    vertex's one-ring."""
    b, s, _ = x.shape
    p2 = np.einsum("bmi,bmi->bm", pts, pts)
    p2[~valid] = np.inf
    pts = pts * -2.0
    d2 = np.matmul(x, pts.transpose(0, 2, 1))  # -2 x.p, by batched BLAS (the bulk of this test)
    d2 += p2[:, None, :]
    j = np.argmin(d2, axis=2)
    nearest = np.take_along_axis(pid, j, axis=1)  # (B, S)
    low = np.take_along_axis(d2, j[..., None], axis=2)[..., 0]
    del d2
    dist = np.sqrt(np.maximum(low + np.einsum("bsi,bsi->bs", x, x), 0.0))
    near = ok & (dist <= allowed)
    ratio = dist / allowed
    rest = np.flatnonzero((ok & ~near).ravel())
    if rest.size:
        ring = ring_distance(data, x.reshape(-1, 3)[rest], nearest.ravel()[rest], dist.ravel()[rest], allowed)
        flat = near.ravel()
        flat[rest[ring <= allowed]] = True
        near = flat.reshape(b, s)
        ratio.reshape(-1)[rest] = ring / allowed
    return near, ratio

