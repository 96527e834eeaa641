"""Error-bounded edge collapse of a polygonized mesh, on the field itself.

`simplify(fld, V, N, F, tolerance, reach)` removes triangles where the
surface is flat enough for larger ones: the shortest edges first (to within
LENGTH_BUCKET), each a half-edge collapse (the endpoint of lower valence
moves onto the other, so every vertex stays one the polygonizer put on the
zero set, with its gradient normal), accepted only when every triangle it
changes stays within `tolerance` of the zero set (first order
|f| / |grad f| at its centroid and at the midpoints of its new edges, after
a cheap curvature estimate from the vertex normals), does not turn over and
does not become a needle.

It is vectorised in passes: each pass takes an independent set of edges
(an edge is taken when its rank is the lowest of all candidate edges that
touch its two closed one-rings, so no triangle is changed by two collapses),
tests them all at once and applies the accepted ones. Collapses keep the
mesh a closed 2-manifold where it is one: edges touching the boundary are
never collapsed, and an edge is only collapsed when its endpoints share
exactly two neighbours (the link condition), which rules out fins, doubled
faces and pinched vertices. Edges rejected once are tried again only after
a collapse changed their neighbourhood.
"""

from __future__ import annotations

import numpy as np

from .field import SlimField
from .measure import EDGE_KEY, mesh_edges

MAX_PASSES = 40
# A pass that collapses fewer than this share of the faces ends the job:
# the rest is a long tail of rejected or blocked edges.
MIN_PASS_GAIN = 0.02
# A changed triangle may turn by at most ~70 degrees (cosine) and must keep a
# quality 4 sqrt(3) area / sum(l^2) (1 for equilateral) of this much, or at
# least that of the worst triangle it replaces: render normals come from the
# field, but needles still alias under Cycles' ray offsets.
MIN_NORMAL_COSINE = 0.35
MIN_QUALITY = 0.15
LENGTH_BUCKET = 1.5  # edges within this length ratio count as equally short (random order among them)
SELECT_ROUNDS = 3  # rounds of independent-set selection per pass (each adds fewer edges)
ESTIMATE_MARGIN = 2.0  # the curvature estimate may exceed the tolerance this much before a candidate is measured
BIG = np.iinfo(np.int64).max

__all__ = ["simplify"]


def simplify(fld: SlimField, V: np.ndarray, N: np.ndarray, F: np.ndarray, tolerance: float, reach: float = 0.0,
             report=None):
    """Returns (V, N, F, stats). report(fraction, message) as polygonize's."""
    V = np.array(V, dtype=np.float64)
    N = np.array(N, dtype=np.float64)
    F = np.array(F, dtype=np.int64)
    nv = len(V)
    stamp = np.zeros(nv, dtype=np.int64)  # last pass that changed a vertex's one-ring
    rejected_keys = np.zeros(0, np.int64)  # sorted edge keys rejected ...
    rejected_pass = np.zeros(0, np.int64)  # ... in this pass
    faces_in = len(F)
    rng = np.random.default_rng(0)  # tie-breaks only: the result is reproducible
    passes = collapsed = 0
    for passes in range(1, MAX_PASSES + 1):
        edges, face_edges = mesh_edges(F)
        a, b = edges[:, 0], edges[:, 1]
        keys = a * EDGE_KEY + b
        uses = np.bincount(face_edges.ravel(), minlength=len(edges))
        boundary = np.zeros(nv, dtype=bool)
        boundary[edges[uses != 2].ravel()] = True
        cand = ~boundary[a] & ~boundary[b]
        if rejected_keys.size:
            pos = np.minimum(np.searchsorted(rejected_keys, keys), len(rejected_keys) - 1)
            hit = rejected_keys[pos] == keys
            stale = hit & (np.maximum(stamp[a], stamp[b]) <= rejected_pass[pos])
            cand &= ~stale
        idx = np.flatnonzero(cand)
        if idx.size == 0:
            break
        length = np.linalg.norm(V[b[idx]] - V[a[idx]], axis=1)
        # Shortest first, but only to within LENGTH_BUCKET: ties broken at
        # random make the independent sets larger than a strict order would
        # (whose local minima are sparse along chains of edges).
        bucket = np.floor(np.log(np.maximum(length, 1e-300)) / np.log(LENGTH_BUCKET))
        rank = np.full(len(edges), BIG, dtype=np.int64)
        rank[idx[np.lexsort((rng.random(idx.size), bucket))]] = np.arange(idx.size)
        sel = _independent_edges(edges, rank, nv)
        valence = np.bincount(edges.ravel(), minlength=nv)
        # Half-edge collapse: the endpoint of lower valence goes, so vertices
        # stay where the polygonizer put them (on f = 0, with its normals).
        flip = valence[a[sel]] > valence[b[sel]]
        keep_v = np.where(flip, a[sel], b[sel])
        gone_v = np.where(flip, b[sel], a[sel])
        ok = _try_collapses(fld, V, N, F, edges, keep_v, gone_v, tolerance, reach, nv)
        acc, rej = sel[ok], sel[~ok]
        if rej.size:
            order = np.argsort(np.concatenate([rejected_keys, keys[rej]]), kind="stable")
            allk = np.concatenate([rejected_keys, keys[rej]])[order]
            allp = np.concatenate([rejected_pass, np.full(rej.size, passes)])[order]
            last = np.ones(len(allk), dtype=bool)
            last[:-1] = allk[1:] != allk[:-1]
            rejected_keys, rejected_pass = allk[last], allp[last]
        if acc.size:
            keep_v, gone_v = keep_v[ok], gone_v[ok]
            remap = np.arange(nv)
            remap[gone_v] = keep_v
            F = remap[F]
            F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])]
            # The new vertex and its neighbours have a new one-ring.
            touched = np.zeros(nv, dtype=bool)
            touched[keep_v] = True
            near = touched[F].any(axis=1)
            stamp[np.unique(F[near])] = passes
            collapsed += int(acc.size)
        if report is not None:
            report(min(passes / 20, 1.0), f"simplifying: {len(F)} faces")
        if acc.size < MIN_PASS_GAIN * max(len(F), 1):
            break
    used = np.zeros(nv, dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    stats = {"faces_before": int(faces_in), "collapses": collapsed, "passes": passes}
    return V[used], N[used], remap[F].astype(np.int64), stats


def _independent_edges(edges, rank, nv, rounds: int = SELECT_ROUNDS):
    """Edges (ids) no two of which touch a common face: an edge is taken
    when its rank is the lowest of all candidate edges touching the closed
    one-rings of its endpoints; then the edges clear of those taken compete
    again, `rounds` times (ranks: BIG = not a candidate)."""
    a, b = edges[:, 0], edges[:, 1]
    rank = rank.copy()
    taken = []
    for _ in range(rounds):
        live = rank < BIG
        if not live.any():
            break
        r1 = np.full(nv, BIG, dtype=np.int64)
        np.minimum.at(r1, a, rank)
        np.minimum.at(r1, b, rank)
        r2 = r1.copy()
        np.minimum.at(r2, a, r1[b])
        np.minimum.at(r2, b, r1[a])
        sel = np.flatnonzero(live & (rank == r2[a]) & (rank == r2[b]))
        if sel.size == 0:
            break
        taken.append(sel)
        # Blocked: the closed one-rings of the taken edges' endpoints; an edge
        # with an endpoint there would share a face with a taken one.
        blocked = np.zeros(nv, dtype=bool)
        blocked[edges[sel].ravel()] = True
        ring = blocked[a] | blocked[b]
        blocked[edges[ring].ravel()] = True
        rank[blocked[a] | blocked[b]] = BIG
    return np.concatenate(taken) if taken else np.zeros(0, np.int64)


def _try_collapses(fld: SlimField, V, N, F, edges, keep_v, gone_v, tolerance, reach, nv):
    """Test moving gone_v onto keep_v (the edges are independent: no face
    touches two of them). Returns accepted (S,) bool."""
    s = len(keep_v)
    ok = np.ones(s, dtype=bool)
    if s == 0:
        return ok
    # Link condition: the endpoints share exactly the two vertices opposite the edge.
    owner = np.full(nv, -1, dtype=np.int64)
    owner[keep_v] = np.arange(s)
    owner[gone_v] = np.arange(s)
    u, w = edges[:, 0], edges[:, 1]
    pairs = []
    for x, y in ((u, w), (w, u)):
        m = owner[x] >= 0
        pairs.append(np.stack([owner[x[m]], y[m]], 1))
    pairs = np.concatenate(pairs)
    pairs = pairs[(pairs[:, 1] != keep_v[pairs[:, 0]]) & (pairs[:, 1] != gone_v[pairs[:, 0]])]
    pk, counts = np.unique(pairs[:, 0] * np.int64(nv) + pairs[:, 1], return_counts=True)
    ok &= np.bincount(pk[counts == 2] // nv, minlength=s) == 2

    # The faces around gone_v that survive, with it moved onto keep_v.
    at_gone = np.zeros(nv, dtype=bool)
    at_gone[gone_v] = True
    fi = np.flatnonzero(at_gone[F].any(axis=1))
    fo = owner[F[fi]].max(axis=1)
    moved = F[fi] == gone_v[fo][:, None]
    survive = ~(F[fi] == keep_v[fo][:, None]).any(axis=1)
    fi, col, moved = fi[survive], fo[survive], moved[survive]
    old = V[F[fi]]  # (M, 3, 3)
    new = np.where(moved[:, :, None], V[keep_v[col]][:, None, :], old)
    nrm = np.where(moved[:, :, None], N[keep_v[col]][:, None, :], N[F[fi]])
    n_old = np.cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])
    n_new = np.cross(new[:, 1] - new[:, 0], new[:, 2] - new[:, 0])
    area_old = np.linalg.norm(n_old, axis=1)
    area_new = np.linalg.norm(n_new, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cosine = np.einsum("ij,ij->i", n_old, n_new) / (area_old * area_new)
        q_old = _quality(old, area_old)
        q_new = _quality(new, area_new)
    worst_old = np.full(s, np.inf)
    np.minimum.at(worst_old, col, np.nan_to_num(q_old, nan=0.0))
    bad = ~(cosine >= MIN_NORMAL_COSINE) | ~(area_new > 0) | ~(q_new >= np.minimum(MIN_QUALITY, worst_old[col]))
    # Curvature estimate of the chord error, kappa L^2 / 8 with kappa ~ the
    # turn of the vertex normals along each edge: only candidates it clears
    # (with margin) cost field evaluations.
    turn = np.linalg.norm(nrm - np.roll(nrm, -1, axis=1), axis=2)
    span = np.linalg.norm(new - np.roll(new, -1, axis=1), axis=2)
    bad |= (turn * span).max(axis=1) / 8 > ESTIMATE_MARGIN * tolerance
    ok &= np.bincount(col, bad, minlength=s) == 0
    live = ok[col]
    fi, col, new, moved = fi[live], col[live], new[live], moved[live]
    # The measure: each changed face's centroid and the midpoints of the
    # edges from the kept vertex to its new neighbours (each shared by two of
    # the faces; the faces' third edges are unchanged), as a first-order
    # distance |f| / |grad f| (the extension within reach; NaN beyond: bad).
    ends = F[fi][np.roll(moved, -1, axis=1)]  # the vertex after the moved one in each face
    spoke = np.unique(col * np.int64(nv) + ends)
    spoke_owner, spoke_end = spoke // nv, spoke % nv
    samples = np.concatenate([new.mean(axis=1), 0.5 * (V[keep_v[spoke_owner]] + V[spoke_end])])
    sample_owner = np.concatenate([col, spoke_owner])
    smp = fld.evaluate_extended(samples, reach, with_gradient=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.abs(smp.value) / np.linalg.norm(smp.gradient, axis=1)
    ok &= np.bincount(sample_owner, ~(dist <= tolerance), minlength=s) == 0  # NaN is out of reach: bad
    return ok


def _quality(tri: np.ndarray, twice_area: np.ndarray) -> np.ndarray:
    l2 = np.sum((tri - np.roll(tri, -1, axis=1)) ** 2, axis=(1, 2))
    return 2.0 * np.sqrt(3.0) * twice_area / l2
