"""Consistent node signs for models that are not oriented.

A SLIM read from a file whose node signs are arbitrary (a `.slim2t` with
negative degree, as the authors' viewer writes) has no global inside and
outside. Each node's zero set is still right, so the signs can be recovered
from the overlaps:

1. Samples: every node's centre is projected onto its own zero set, plus
   four points around it along the surface (all Newton-projected, local).
2. Evidence: a sample of node i that lies inside node j's support AND on
   j's zero set (within ON_SURFACE of the smaller radius, so the two sides of
   a thin plate never vote) adds w_i w_j (n_i . n_j) to the pair (i, j), with
   n the unit gradients and w the support weights there.
3. Signs: a greedy maximum-confidence spanning forest from the most
   connected node of every component (in vectorized waves, strongest edges
   first), then a few rounds of weighted majority vote.
4. Inside/outside per component: the flux sum_i r_i^2 n_i . (p_i - centroid)
   of a closed surface is 3 x its volume > 0 with outward normals; a
   component where it is negative is flipped. The centroid is the model's,
   which decides open components (a best guess). Inner shells of a hollow
   solid come out with outward normals too: a limitation.

When the evidence cannot be satisfied (a non-orientable surface, or nodes
that contradict each other), orient_model raises SlimInputError instead of
guessing.
"""

from __future__ import annotations

import numpy as np

from ..errors import SlimInputError
from .field import SupportIndex, bounded_distance
from ..model import SlimModel
from ..model.polynomial import coefficient_columns, evaluate_jet, gradient
from ..model.projection import project_local

ON_SURFACE = 0.1  # a sample is on node j's surface within this x min(r_i, r_j)
TANGENT_OFFSET = 0.4  # extra samples start this far (local units) along the surface
MAX_CONFLICT = 0.01  # refuse when more than this share of the evidence disagrees
STRONG = 0.25  # ... counting edges whose confidence is >= STRONG x the median
# Samples are projected onto their own node's zero set (local units) to
# 1e-9 of its radius, far inside ON_SURFACE's 0.1, and kept only inside 0.95
# of the support (where the node's polynomial describes the surface) and
# with a usable normal (|grad g| > 1e-12).
SAMPLE_TOLERANCE = 1e-9
SAMPLE_STEPS = 10
SAMPLE_SUPPORT = 0.95
SAMPLE_MIN_GRADIENT = 1e-12


def orient_model(model: SlimModel) -> SlimModel:
    """A copy of `model` with node signs made consistent (coefficients of
    flipped nodes negated) and oriented=True; metadata['orientation'] says
    what was done. An oriented model is returned as a copy unchanged."""
    if model.oriented:
        return model.copy()
    signs, info = orientation_signs(model)
    out = model.copy()
    out.coeffs = out.coeffs * signs[:, None]
    out.oriented = True
    out.metadata["orientation"] = info
    return out


def orientation_signs(model: SlimModel) -> tuple[np.ndarray, dict]:
    """(+1/-1 per node, summary) making the node signs consistent."""
    n = model.node_count
    if n == 0:
        raise SlimInputError("the model has no nodes: nothing to orient")
    x, owner, normal = _surface_samples(model)
    i, j, score, weight = _pair_evidence(model, x, owner, normal)
    conf = np.abs(score)
    labels = connected_labels(n, i, j)
    signs = _spanning_signs(n, i, j, score, labels)
    signs = _majority_vote(signs, i, j, score)

    conflict = signs[i] * signs[j] * score < 0
    strong = conf >= STRONG * (np.median(conf) if conf.size else 0.0)
    total = conf[strong].sum()
    bad = conf[strong & conflict].sum()
    share = float(bad / total) if total > 0 else 0.0
    if share > MAX_CONFLICT:
        raise SlimInputError(
            f"cannot orient the model: {100 * share:.1f}% of the overlap evidence between nodes disagrees "
            f"with the most consistent choice of signs found ({int(np.sum(strong & conflict))} conflicting node pairs); "
            "the surface may be non-orientable or the nodes may contradict each other")
    signs = _outward(model, signs, labels, x, owner, normal)
    info = {
        "method": "overlap sign propagation",
        "flipped_nodes": int(np.sum(signs < 0)),
        "components": int(len(np.unique(labels))),
        "pairs": int(len(i)),
        "conflict_share": share,
        "nodes_without_evidence": int(n - len(np.unique(np.concatenate([i, j])))) if len(i) else n,
    }
    return signs, info


# ---------------------------------------------------------------- evidence
def _project_local(coeffs: np.ndarray, u: np.ndarray, owner: np.ndarray | None = None):
    """Rows of u projected onto their own node's zero set; (u, converged)."""
    return project_local(coeffs, u, owner=owner, tolerance=SAMPLE_TOLERANCE, steps=SAMPLE_STEPS,
                         min_gradient=SAMPLE_MIN_GRADIENT, support_radius=SAMPLE_SUPPORT)


def _surface_samples(model: SlimModel):
    """(points (S, 3), owner node (S,), unit normal (S, 3)) on each node's own
    zero set: the foot point of its centre and four neighbours of it."""
    n = model.node_count
    k = model.coeffs
    foot, ok = _project_local(k, np.zeros((n, 3)))
    G = gradient(k, foot)
    nrm = G / np.maximum(np.linalg.norm(G, axis=1, keepdims=True), 1e-300)
    helper = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(nrm, helper)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    t2 = np.cross(nrm, t1)
    starts = [foot] + [foot + TANGENT_OFFSET * s * t for t in (t1, t2) for s in (1.0, -1.0)]
    owners = np.tile(np.arange(n), len(starts))
    u0 = np.concatenate(starts)
    u, good = _project_local(k, u0, owners)
    good &= np.tile(ok, len(starts))
    u, owners = u[good], owners[good]
    Gs = gradient(k[owners], u)
    normal = Gs / np.linalg.norm(Gs, axis=1, keepdims=True)
    x = model.centers[owners] + model.radii[owners, None] * u
    return x, owners, normal


def _pair_evidence(model: SlimModel, x, owner, normal):
    """Unordered node pairs (i < j) with their summed agreement score and
    weight (see the module docstring)."""
    index = SupportIndex(model.centers, model.radii)
    cols = np.ascontiguousarray(np.stack(coefficient_columns(model.coeffs)))
    keys, scores, weights = [], [], []
    step = 20_000
    for lo in range(0, len(x), step):
        pi, nj = index.pairs(x[lo:lo + step])
        pi = pi + lo
        ni = owner[pi]
        keep = nj != ni
        pi, ni, nj = pi[keep], ni[keep], nj[keep]
        rj = model.radii[nj]
        u = (x[pi] - model.centers[nj]) / rj[:, None]
        jet = evaluate_jet([c[nj] for c in cols], u, order=1)
        d, _ = bounded_distance(jet)
        G = jet.gradient
        gn = np.linalg.norm(G, axis=1)
        on = (np.abs(d) * rj <= ON_SURFACE * np.minimum(model.radii[ni], rj)) & (gn > 0)
        pi, ni, nj, u, G, gn = pi[on], ni[on], nj[on], u[on], G[on], gn[on]
        ui = (x[pi] - model.centers[ni]) / model.radii[ni, None]
        w = (1 - np.einsum("ij,ij->i", ui, ui)) ** 2 * (1 - np.einsum("ij,ij->i", u, u)) ** 2
        agree = np.einsum("ij,ij->i", normal[pi], G) / gn
        a, b = np.minimum(ni, nj), np.maximum(ni, nj)
        keys.append(a * model.node_count + b)
        scores.append(w * agree)
        weights.append(w)
    key = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    score = np.bincount(inv, np.concatenate(scores) if scores else None, minlength=len(uniq))
    weight = np.bincount(inv, np.concatenate(weights) if weights else None, minlength=len(uniq))
    keep = np.abs(score) > 0
    uniq, score, weight = uniq[keep], score[keep], weight[keep]
    return uniq // model.node_count, uniq % model.node_count, score, weight


# ---------------------------------------------------------------- signs
def connected_labels(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Component label (its smallest member) of each of n vertices joined by
    edges a-b: vectorized hooking and pointer jumping."""
    parent = np.arange(n)
    while a.size:
        pa, pb = parent[a], parent[b]
        if np.all(pa == pb):
            break
        np.minimum.at(parent, np.maximum(pa, pb), np.minimum(pa, pb))
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt
    return parent


def _spanning_signs(n, i, j, score, labels) -> np.ndarray:
    """Grow every component from its most connected node, in waves: each
    unsigned neighbour of the signed set takes its sign over its strongest
    edge into the set, strong edges first."""
    conf = np.abs(score)
    signs = np.zeros(n)
    strength = np.bincount(i, conf, minlength=n) + np.bincount(j, conf, minlength=n)
    order = np.lexsort((-strength, labels))
    first = np.ones(n, dtype=bool)
    first[1:] = labels[order][1:] != labels[order][:-1]
    signs[order[first]] = 1.0
    best_edge = np.zeros(n)
    np.maximum.at(best_edge, i, conf)
    np.maximum.at(best_edge, j, conf)
    src = np.concatenate([i, j])
    dst = np.concatenate([j, i])
    s2 = np.concatenate([score, score])
    c2 = np.concatenate([conf, conf])
    while True:
        cand = (signs[src] != 0) & (signs[dst] == 0)
        if not cand.any():
            break
        cs, cd, cc = src[cand], dst[cand], c2[cand]
        pick = np.lexsort((-cc, cd))  # per destination, strongest first
        cs, cd, cc, sc = cs[pick], cd[pick], cc[pick], s2[cand][pick]
        lead = np.ones(len(cd), dtype=bool)
        lead[1:] = cd[1:] != cd[:-1]
        cs, cd, cc, sc = cs[lead], cd[lead], cc[lead], sc[lead]
        # Wait for a stronger link when this one is weak for its node, unless
        # nothing better is offered this wave.
        ready = cc >= 0.5 * best_edge[cd]
        if not ready.any():
            ready = cc >= 0.5 * cc.max()
        signs[cd[ready]] = signs[cs[ready]] * np.sign(sc[ready])
    signs[signs == 0] = 1.0  # nodes without any evidence keep their sign
    return signs


def _majority_vote(signs, i, j, score, rounds: int = 8) -> np.ndarray:
    """Flip nodes whose weighted neighbours mostly disagree with them."""
    n = len(signs)
    for _ in range(rounds):
        vote = np.bincount(i, score * signs[j], minlength=n) + np.bincount(j, score * signs[i], minlength=n)
        wrong = vote * signs < 0
        if not wrong.any():
            break
        signs = np.where(wrong, -signs, signs)
    return signs


def _outward(model: SlimModel, signs, labels, x, owner, normal) -> np.ndarray:
    """Flip components whose oriented normals point inwards: negative flux
    about the model's centroid (for a closed component the centroid does not
    matter; for an open one it decides, as the best available guess)."""
    uniq, comp = np.unique(labels, return_inverse=True)
    w = model.radii[owner] ** 2
    centroid = (w[:, None] * x).sum(axis=0) / max(float(w.sum()), 1e-300)
    flux = np.bincount(comp[owner], w * signs[owner] * np.einsum("ij,ij->i", normal, x - centroid),
                       minlength=len(uniq))
    return np.where(flux[comp] < 0, -signs, signs)
