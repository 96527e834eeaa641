"""The global partition-of-unity function of a SLIM, for polygonization.

    f(x) = sum_i w_i(x) d_i(x) / sum_i w_i(x)

over the drawn nodes (the leaves), with the weight of docs/RENDERING.md,
w_i = (1 - rho^2)^2, rho = |x - c_i| / r_i (C1, zero with its derivative on
the support boundary), and d_i the node's polynomial turned into a signed
distance in model units:

    d_i = r_i g / sqrt(|grad g|^2 + g^2)        (g, grad g in local units)

Near the zero set this is the first-order distance r g / |grad g| (they
differ by O(d^3)); away from it, it stays within [-r, r] where grad g
vanishes (the centre of a sphere quadric), so no node can swamp its
neighbours with a huge value. The zero set of every d_i is exactly that of
g_i, so nodes that agree on a surface blend to exactly that surface.

Outside every support f is undefined (NaN, `covered` False): a SLIM has no
background value, so nothing closes up at support boundaries.
`evaluate_extended` continues it a bounded `reach` past the supports (a
Shepard blend of the nearby nodes' d_i, continuous with f) for the
polygonizer's lattice points in thin gaps between supports.

Evaluation is vectorized over point batches; `SupportIndex` finds the
(point, node) pairs with the point inside the node's support, so the cost is
O(points x overlapping nodes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SlimInputError
from ..model import SlimModel
from ..model.polynomial import PolynomialJet, coefficient_columns, evaluate_jet
from ..model.pou import pou_weight_from, pou_weight_gradient

# A point is on f = 0 when |f| / |grad f| is within this x the mean support
# radius (polygonize's seeds and refinement, measure.zero_set_distance): far
# below any lattice cell, still ~1e7 x the float64 resolution of f.
ZERO_SET_TOLERANCE = 1e-9
_POINTS_PER_BATCH = 12_500  # x ~10-40 overlapping nodes: a few 100 k pairs per numpy batch
_FINE_GRID_NODES = 200_000  # above this, cells of a full radius (a quarter of the entries)


class SupportIndex:
    """Hashed grids of support spheres: which nodes contain which points.

    Nodes are grouped in bands of radii within a factor 2; each band has a
    grid of cell size = half its largest radius, and every node is listed in
    the (at most 5 x 5 x 5) cells its support's bounding box touches. A query
    looks up one cell per point and band, then keeps exact containments.
    """

    def __init__(self, centers: np.ndarray, radii: np.ndarray):
        self.centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        self.radii = np.asarray(radii, dtype=np.float64).reshape(-1)
        self._bands = []
        if len(self.radii) == 0:
            return
        band = np.floor(np.log2(self.radii / self.radii.min())).astype(np.int64)
        # Half-radius cells halve the candidates per query (each node is listed
        # in up to 5^3 cells); very large models keep memory down instead.
        fraction = 0.5 if len(self.radii) <= _FINE_GRID_NODES else 1.0
        for b in np.unique(band):
            nodes = np.flatnonzero(band == b)
            cell = fraction * float(self.radii[nodes].max())
            c, r = self.centers[nodes], self.radii[nodes][:, None]
            # Each band's grid spans only its own nodes: a cluster of tiny
            # nodes in a large model gets a small grid of small cells.
            lo = (c - r).min(axis=0)
            first = np.floor((c - r - lo) / cell).astype(np.int64)
            last = np.floor((c + r - lo) / cell).astype(np.int64)
            dims = last.max(axis=0) + 1
            if float(np.prod(dims.astype(np.float64))) > 2.0 ** 62:
                raise SlimInputError("node supports span too many grid cells (radii far too small for the model size)")
            keys, owner = _listed_cells(first, last, dims, nodes)
            self._bands.append((cell, lo, dims, keys, owner))

    def pairs(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point index, node index) of every point strictly inside a support."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pis, nis = [], []
        for cell, lo, dims, keys, owner in self._bands:
            ijk = np.clip(np.floor((points - lo) / cell), -1, dims).astype(np.int64)  # far points stay in int range
            valid = np.all((ijk >= 0) & (ijk < dims), axis=1)
            pidx = np.flatnonzero(valid)
            k = _cell_keys(ijk[pidx], dims)
            start = np.searchsorted(keys, k, side="left")
            stop = np.searchsorted(keys, k, side="right")
            pi, slot = _expand_ranges(pidx, start, stop - start)
            ni = owner[slot]
            diff = points[pi] - self.centers[ni]
            inside = np.einsum("ij,ij->i", diff, diff) < self.radii[ni] ** 2
            pis.append(pi[inside])
            nis.append(ni[inside])
        if not pis:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(pis), np.concatenate(nis)


def _listed_cells(first: np.ndarray, last: np.ndarray, dims: np.ndarray, nodes: np.ndarray):
    """(cell keys, owning node) of every cell in each node's box [first,
    last] (per axis), sorted by key and, within a key, by node. The key
    of (i, j, k) is built per axis by broadcasting (no (n, span^3, 3) cell
    array) and, where key * n fits in int64, key and node are packed into
    one integer and sorted by value (no argsort and gathers): a
    million-leaf model's index is built several times per render mesh."""
    span = int((last - first).max()) + 1
    steps = np.arange(span)
    axis = [first[:, k, None] + steps for k in range(3)]  # (n, span) cell index per axis
    ok = [axis[k] <= last[:, k, None] for k in range(3)]
    keys = (axis[0][:, :, None, None]
            + dims[0] * (axis[1][:, None, :, None] + dims[1] * axis[2][:, None, None, :]))
    inside = ok[0][:, :, None, None] & ok[1][:, None, :, None] & ok[2][:, None, None, :]
    counts = inside.reshape(len(nodes), -1).sum(axis=1)
    keys = keys[inside]
    n = len(nodes)
    if float(dims.prod(dtype=np.float64)) * n < 2.0 ** 62:
        packed = keys * n + np.repeat(np.arange(n, dtype=np.int64), counts)
        packed.sort()
        keys, local = np.divmod(packed, n)
        return keys, nodes[local]
    owner = np.repeat(nodes, counts)
    order = np.argsort(keys, kind="stable")
    return keys[order], owner[order]


def _cell_keys(ijk: np.ndarray, dims: np.ndarray) -> np.ndarray:
    return ijk[..., 0] + dims[0] * (ijk[..., 1] + dims[1] * ijk[..., 2])


def _expand_ranges(owner: np.ndarray, start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ranges [start, start + count) owned by `owner`: (owner, position)
    of every element, without a Python loop."""
    total = int(count.sum())
    rep_owner = np.repeat(owner, count)
    base = np.repeat(start - (np.cumsum(count) - count), count)
    return rep_owner, base + np.arange(total)


def local_distance(coeffs, u: np.ndarray, with_gradient: bool = False):
    """Bounded first-order distance g / sqrt(|grad g|^2 + g^2) in local units
    for paired rows: coeffs (P, 20) (trimmed here to the columns in use) or
    a sequence of 4, 10 or 20 per-pair columns, u (P, 3); with_gradient adds
    its gradient with respect to u (else None)."""
    if isinstance(coeffs, np.ndarray):
        coeffs = coefficient_columns(coeffs)
    return bounded_distance(evaluate_jet(coeffs, u, order=2 if with_gradient else 1), with_gradient)


def bounded_distance(jet: PolynomialJet, with_gradient: bool = False):
    """d = g / s, s^2 = |G|^2 + g^2, from a jet of order >= 1 (>= 2 for the
    gradient), and with_gradient its gradient (G |G|^2 - g H G) / s^3."""
    g, gx, gy, gz = jet.value, jet.dx, jet.dy, jet.dz
    GG = gx * gx + gy * gy + gz * gz
    s2 = GG + g * g
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_s = np.where(s2 > 0, 1.0 / np.sqrt(s2), 0.0)
    d = g * inv_s
    if not with_gradient:
        return d, None
    c = inv_s ** 3
    a = GG * c
    b = g * c
    grad = np.empty((len(g), 3))
    grad[:, 0] = gx * a - b * (jet.hxx * gx + jet.hxy * gy + jet.hzx * gz)
    grad[:, 1] = gy * a - b * (jet.hxy * gx + jet.hyy * gy + jet.hyz * gz)
    grad[:, 2] = gz * a - b * (jet.hzx * gx + jet.hyz * gy + jet.hzz * gz)
    return d, grad


@dataclass
class FieldSample:
    value: np.ndarray  # (M,) f, NaN where no support covers the point
    weight: np.ndarray  # (M,) sum of weights (0 outside all supports)
    gradient: np.ndarray | None = None  # (M, 3) grad f, NaN where uncovered

    @property
    def covered(self) -> np.ndarray:
        return self.weight > 0


class SlimField:
    """f(x) of a model's drawn nodes (the leaves, or `nodes`).

    The model must be oriented (see orient.py for models that are not);
    `signs` (+1/-1 per model node) flips nodes without copying the model.
    """

    def __init__(self, model: SlimModel, nodes: np.ndarray | None = None, signs: np.ndarray | None = None):
        if model.node_count == 0:
            raise SlimInputError("the model has no nodes: there is no surface to evaluate")
        if not model.oriented and signs is None:
            raise SlimInputError(
                "the model is not oriented (its node signs are not consistent, e.g. a .slim2t with "
                "negative degree): orient it first with slim_addon.core.mesh.orient_model")
        idx = model.leaf_indices() if nodes is None else np.asarray(nodes, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            raise SlimInputError("no nodes selected for the field")
        self.model = model
        self.nodes = idx
        self.centers = model.centers[idx]
        self.radii = model.radii[idx]
        coeffs = model.coeffs[idx]
        if signs is not None:
            signs = np.asarray(signs, dtype=np.float64).reshape(-1)
            if signs.shape != (model.node_count,) or not np.all(np.abs(signs) == 1):
                raise SlimInputError(f"signs must be {model.node_count} values of +1 or -1")
            coeffs = coeffs * signs[idx][:, None]
        self.coeffs = coeffs
        # Per-monomial rows, so a batch gathers only the columns in use.
        self._columns = np.ascontiguousarray(np.stack(coefficient_columns(coeffs)))
        self.index = SupportIndex(self.centers, self.radii)
        self._reach_index = None  # (reach, SupportIndex of the inflated supports)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.radii[:, None]
        return (self.centers - r).min(axis=0), (self.centers + r).max(axis=0)

    def evaluate(self, points: np.ndarray, with_gradient: bool = False) -> FieldSample:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        m = len(points)
        num = np.zeros(m)
        den = np.zeros(m)
        gnum = np.zeros((m, 3)) if with_gradient else None  # sum grad(w) d + w grad(d)
        gden = np.zeros((m, 3)) if with_gradient else None  # sum grad(w)
        for lo, hi in _batches(m, _POINTS_PER_BATCH):
            pi, ni = self.index.pairs(points[lo:hi])
            r = self.radii[ni]
            u = (points[lo:hi][pi] - self.centers[ni]) / r[:, None]
            rho2 = np.einsum("ij,ij->i", u, u)
            one_minus = 1.0 - rho2
            w = pou_weight_from(one_minus)
            d_local, dgrad = local_distance([col[ni] for col in self._columns], u, with_gradient)
            d = d_local * r
            pi = pi + lo
            num += np.bincount(pi, w * d, minlength=m)
            den += np.bincount(pi, w, minlength=m)
            if with_gradient:
                wgrad = pou_weight_gradient(one_minus, u, r)
                contrib = wgrad * d[:, None] + w[:, None] * dgrad
                for axis in range(3):
                    gnum[:, axis] += np.bincount(pi, contrib[:, axis], minlength=m)
                    gden[:, axis] += np.bincount(pi, wgrad[:, axis], minlength=m)
        covered = den > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            value = np.where(covered, num / den, np.nan)
            grad = None
            if with_gradient:
                grad = (gnum - value[:, None] * gden) / den[:, None]
                grad[~covered] = np.nan
        return FieldSample(value, den, grad)

    def value(self, points: np.ndarray) -> np.ndarray:
        return self.evaluate(points).value

    def sign_beyond(self, points: np.ndarray, reach: float) -> np.ndarray:
        """For points outside all supports: the sign of f at the nearest point
        of the nearest support (within `reach` of its sphere), 0 where no
        support is that close. This is no value of f, only the side of the
        surface that the covered region next to the point is on."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(points))
        p, n, offset, dist = self._nearest_support(points, reach)
        if p.size == 0:
            return out
        scale = (1 - 1e-6) * self.radii[n] / np.maximum(dist, 1e-300)
        f = self.value(self.centers[n] + offset * scale[:, None])
        out[p] = np.where(np.isfinite(f), np.sign(f), 0.0)
        return out

    def evaluate_extended(self, points: np.ndarray, reach: float, with_gradient: bool = False) -> FieldSample:
        """f where a support covers the point; outside all supports but within
        `reach` of some, a Shepard blend of those nodes' own distances d_i
        (their polynomials continued past the sphere), so thin gaps between
        supports get a value and a side:

            e(x) = sum_i v_i d_i / sum_i v_i,   v_i = ((reach - gap_i) / gap_i)^2,  gap_i = |x - c_i| - r_i

        v_i grows without bound as x reaches sphere i, so e meets f (= d_i of
        the sphere being left) continuously on the boundary of the union of
        supports, and it is continuous inside the gap, unlike the nearest
        node's d_i. `covered` stays False at extended points; NaN beyond."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        sample = self.evaluate(points, with_gradient)
        idx = np.flatnonzero(~sample.covered)
        if idx.size == 0 or not reach > 0:
            return sample
        value, grad = self._extension(points[idx], float(reach), with_gradient)
        sample.value[idx] = value
        if with_gradient:
            sample.gradient[idx] = grad
        return sample

    def _extension(self, points: np.ndarray, reach: float, with_gradient: bool):
        m = len(points)
        pi, ni = self._pairs_within(points, reach)
        r = self.radii[ni]
        offset = points[pi] - self.centers[ni]
        dist = np.linalg.norm(offset, axis=1)
        gap = np.maximum(dist - r, 1e-12 * r)
        v = ((reach - gap) / gap) ** 2
        d_local, dgrad = local_distance([col[ni] for col in self._columns], offset / r[:, None], with_gradient)
        d = d_local * r
        den = np.bincount(pi, v, minlength=m)
        with np.errstate(divide="ignore", invalid="ignore"):
            value = np.where(den > 0, np.bincount(pi, v * d, minlength=m) / den, np.nan)
        if not with_gradient:
            return value, None
        # dv/dx = -2 reach (reach - gap) / gap^3 * (x - c) / |x - c|; d/dx (r d(u)) = d/du d(u)
        vgrad = (-2.0 * reach * (reach - gap) / gap ** 3 / np.maximum(dist, 1e-300))[:, None] * offset
        contrib = vgrad * (d - value[pi])[:, None] + v[:, None] * dgrad
        grad = np.stack([np.bincount(pi, contrib[:, k], minlength=m) for k in range(3)], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            grad = np.where((den > 0)[:, None], grad / den[:, None], np.nan)
        return value, grad

    def _pairs_within(self, points: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """(point index, node index) of every point within `reach` of a
        support sphere. One index of inflated supports serves every reach up
        to its own (the pairs are then filtered): callers alternate between
        two reaches (the lattice's signs, the extension), and rebuilding
        per call cost a million-leaf render mesh half its time."""
        if self._reach_index is None or self._reach_index[0] < reach:
            self._reach_index = (reach, SupportIndex(self.centers, self.radii + reach))
        built, index = self._reach_index
        pi, ni = index.pairs(points)
        if built > reach:
            diff = points[pi] - self.centers[ni]
            keep = np.einsum("ij,ij->i", diff, diff) < (self.radii[ni] + reach) ** 2
            pi, ni = pi[keep], ni[keep]
        return pi, ni

    def _nearest_support(self, points: np.ndarray, reach: float):
        """For each point within `reach` of some support sphere: (point index,
        node index of the nearest sphere, offset from its centre, distance)."""
        empty = np.zeros(0, np.int64)
        if len(points) == 0:
            return empty, empty, np.zeros((0, 3)), np.zeros(0)
        pi, ni = self._pairs_within(points, float(reach))
        if pi.size == 0:
            return empty, empty, np.zeros((0, 3)), np.zeros(0)
        offset = points[pi] - self.centers[ni]
        dist = np.linalg.norm(offset, axis=1)
        gap = dist - self.radii[ni]
        order = np.lexsort((gap, pi))
        first = np.ones(len(order), dtype=bool)
        first[1:] = pi[order][1:] != pi[order][:-1]
        nearest = order[first]
        return pi[nearest], ni[nearest], offset[nearest], dist[nearest]


def _batches(n: int, size: int):
    for lo in range(0, n, size):
        yield lo, min(n, lo + size)
