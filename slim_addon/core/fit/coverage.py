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
        for mask, sd in groups:
            sel = np.flatnonzero(mask)
            if sel.size:
                sub_own = None if own is None else (own[0][sel], own[1][sel], own[2])
                sub_exact = None if exact is None or own is None else np.asarray(exact, dtype=bool)[sel]
                out[sel] = _uncovered_radius(data, centers[sel], radii[sel], coeffs[sel], sd, sub_own, rim, sub_exact)
    return out


def _uncovered_radius(data: FitData, centers, radii, coeffs, seeds, own, rim=False, exact=None) -> np.ndarray:
    """uncovered_radius for nodes sharing one seed set, in batches of
    bounded size."""
    out = np.ones(len(centers))
    ns = len(seeds)
    step = max(1, SAMPLE_BATCH // ns)
    if own is not None:
        step = max(1, min(step, OWN_PAIR_BATCH // (ns * OWN_CANDIDATES)))
    reach = COVERAGE_REACH * (COVERAGE_FACTOR * data.tol + COVERAGE_SPACING * float(np.percentile(data.spacing, 99)))
    for lo in range(0, len(centers), step):
        sl = slice(lo, lo + step)
        u, ok = (zero_set_rim_samples if rim else zero_set_samples)(coeffs[sl], seeds)
        x = centers[sl][:, None, :] + radii[sl][:, None, None] * u
        ratio = np.zeros(ok.shape)
        near = np.zeros(ok.shape, dtype=bool)
        if own is not None:
            near, ratio = _near_own_points(data, x, ok, own[0][sl], own[1][sl], own[2])
        flat = np.flatnonzero((ok & ~near).ravel())
        if flat.size and exact is not None and not exact[sl].all():
            flat = _probe_first(data, x.reshape(-1, 3), ratio.reshape(-1), flat, ns, exact[sl], reach)
        if flat.size:
            d, allowed = coverage_distance(data, np.take(x.reshape(-1, 3), flat, axis=0), reach)
            ratio.reshape(-1)[flat] = d / allowed
        ratio = np.where(ok, ratio, 0.0)
        bad = np.flatnonzero(ratio.ravel() > 1.0)
        if bad.size == 0:
            continue
        rho = np.linalg.norm(u.reshape(-1, 3)[bad], axis=1)
        np.minimum.at(out, lo + bad // ns, rho)
    return out


def _probe_first(data: FitData, x, ratio, flat, ns: int, exact, reach: float) -> np.ndarray:
    """Samples `flat` (flat indices into x (B*S, 3)) still to be measured:
    first each node's likeliest miss (its largest `ratio` so far, an upper
    bound from the own points) is measured (`ratio` updated in place; a
    miss leaves it above 1); returned are the other samples, less those of
    nodes already off the data whose radius is not wanted (not `exact`)."""
    node = flat // ns
    # Per node (flat is sorted, so by node) the sample with the largest ratio.
    order = np.lexsort((-ratio[flat], node))
    head = np.r_[True, node[order][1:] != node[order][:-1]]
    probe = flat[order[head]]
    d, allowed = coverage_distance(data, x[probe], reach)
    ratio[probe] = d / allowed
    done = np.zeros(len(exact), dtype=bool)
    done[(probe // ns)[ratio[probe] > 1.0]] = True
    done &= ~exact
    rest = np.ones(len(flat), dtype=bool)
    rest[order[head]] = False
    ratio[flat[rest & done[node]]] = 0.0  # not measured: only the probe's miss counts
    return flat[rest & ~done[node]]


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
    # |x|^2 + |p|^2 - 2 x.p, the cross terms by batched BLAS (the bulk of
    # this test); in place, since (B, S, m) temporaries are the largest here.
    d2 = np.einsum("bsi,bsi->bs", x, x)[:, :, None] + np.einsum("bmi,bmi->bm", pts, pts)[:, None, :]
    cross = np.matmul(x, pts.transpose(0, 2, 1))
    cross *= 2.0
    d2 -= cross
    del cross
    np.copyto(d2, np.inf, where=~valid[:, None, :])
    allowed = COVERAGE_FACTOR * data.tol
    if data.faces is None:
        nrm = np.take(data.normals, pid, axis=0)
        off = np.matmul(x, nrm.transpose(0, 2, 1)) - np.einsum("bmi,bmi->bm", pts, nrm)[:, None, :]
        along = np.sqrt(np.maximum(np.where(valid[:, None, :], d2, 0.0) - off * off, 0.0))
        nearest = np.take_along_axis(pid, np.argmin(d2, axis=2), axis=1)  # (B, S)
        ratio = slab_ratio(data, off, along, data.spacing[nearest][..., None], pid[:, None, :])
        ratio = np.where(valid[:, None, :], ratio, np.inf).min(axis=-1)
        return ok & (ratio <= 1.0), ratio
    j = np.argmin(d2, axis=2)
    nearest = np.take_along_axis(pid, j, axis=1)  # (B, S)
    dist = np.sqrt(np.maximum(np.take_along_axis(d2, j[..., None], axis=2)[..., 0], 0.0))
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

