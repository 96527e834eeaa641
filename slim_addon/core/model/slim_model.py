"""The SLIM model: one array per column, no per-node Python objects.

A model is a forest of nodes.  Node i has a support sphere (centre c_i,
radius r_i), a local polynomial g_i of degree 1, 2 or 3 in radius-scaled
coordinates u = (x - c_i) / r_i (see polynomial.py for the monomial order),
a parent (-1 for roots), a level (0 for roots, parent level + 1 otherwise)
and a fit error in model units, and optionally a colour (linear RGB in
[0, 1], from a scan's vertex colours; `colors` is None for a model without
them, colours.py owns their conversions and blend).  Leaves are the nodes without children; the
renderer draws leaves (or an LOD cut of the hierarchy).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import SlimValidationError
from .colours import check_colors
from .polynomial import N_COEFFS, N_MONOMIALS

DEGREES = (1, 2, 3)


@dataclass
class SlimModel:
    centers: np.ndarray  # (N, 3) float64
    radii: np.ndarray  # (N,) float64, > 0
    degrees: np.ndarray  # (N,) int8 in {1, 2, 3}
    coeffs: np.ndarray  # (N, 20) float64, zero past the degree
    parents: np.ndarray | None = None  # (N,) int64, -1 for roots
    errors: np.ndarray | None = None  # (N,) float64, fit error (model units), >= 0
    oriented: bool = True  # False: node signs are not globally consistent
    metadata: dict[str, Any] = field(default_factory=dict)
    colors: np.ndarray | None = None  # (N, 3) float64 linear RGB in [0, 1], or None: no colours

    def __post_init__(self) -> None:
        self.centers = np.ascontiguousarray(self.centers, dtype=np.float64).reshape(-1, 3)
        n = len(self.centers)
        self.radii = np.ascontiguousarray(self.radii, dtype=np.float64).reshape(-1)
        self.degrees = np.ascontiguousarray(self.degrees).astype(np.int8, copy=False).reshape(-1)
        coeffs = np.asarray(self.coeffs, dtype=np.float64)
        if coeffs.ndim == 2 and coeffs.shape[1] < N_MONOMIALS and coeffs.shape[0] == n:
            coeffs = np.pad(coeffs, ((0, 0), (0, N_MONOMIALS - coeffs.shape[1])))
        self.coeffs = np.ascontiguousarray(coeffs)
        if self.parents is None:
            self.parents = np.full(n, -1, dtype=np.int64)
        self.parents = np.ascontiguousarray(self.parents, dtype=np.int64).reshape(-1)
        if self.errors is None:
            self.errors = np.zeros(n, dtype=np.float64)
        self.errors = np.ascontiguousarray(self.errors, dtype=np.float64).reshape(-1)
        self.oriented = bool(self.oriented)
        self.metadata = dict(self.metadata or {})
        if self.colors is not None:
            self.colors = np.ascontiguousarray(self.colors, dtype=np.float64)
        self._levels: np.ndarray | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def node_count(self) -> int:
        return int(len(self.centers))

    def __len__(self) -> int:
        return self.node_count

    # ------------------------------------------------------------- hierarchy
    @property
    def is_leaf(self) -> np.ndarray:
        """(N,) bool: nodes that no other node names as parent."""
        leaf = np.ones(self.node_count, dtype=bool)
        p = self.parents[self.parents >= 0]
        leaf[p] = False
        return leaf

    @property
    def levels(self) -> np.ndarray:
        """(N,) int32 depth in the forest (roots are level 0).  Requires a
        valid (acyclic) parent array; computed by pointer jumping, O(N log depth)."""
        if self._levels is None:
            self._levels = _levels_from_parents(self.parents)
        return self._levels

    def leaf_indices(self) -> np.ndarray:
        return np.flatnonzero(self.is_leaf)

    def children_csr(self) -> tuple[np.ndarray, np.ndarray]:
        """(offsets (N+1,), child ids) so node i's children are
        ids[offsets[i]:offsets[i+1]]."""
        n = self.node_count
        has_parent = self.parents >= 0
        kids = np.flatnonzero(has_parent)
        order = np.argsort(self.parents[kids], kind="stable")
        kids = kids[order]
        counts = np.bincount(self.parents[kids], minlength=n)
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets, kids

    # --------------------------------------------------------------- geometry
    def bounds(self, leaves_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box (lo, hi) of the support spheres."""
        if self.node_count == 0:
            z = np.zeros(3)
            return z, z.copy()
        sel = self.is_leaf if leaves_only else slice(None)
        c, r = self.centers[sel], self.radii[sel][:, None]
        return (c - r).min(axis=0), (c + r).max(axis=0)

    def bounding_sphere(self, leaves_only: bool = True) -> tuple[np.ndarray, float]:
        """Sphere around the box of the (leaf) supports: root supports of a
        hierarchy are much larger than the surface, so framing uses leaves."""
        lo, hi = self.bounds(leaves_only=leaves_only)
        center = 0.5 * (lo + hi)
        return center, float(0.5 * np.linalg.norm(hi - lo))

    def diagonal(self) -> float:
        lo, hi = self.bounds()
        return float(np.linalg.norm(hi - lo))

    # ------------------------------------------------------------ operations
    def subset(self, keep: np.ndarray) -> "SlimModel":
        """A new model of the nodes in `keep` (bool mask or indices); parents
        outside the subset become -1."""
        idx = np.flatnonzero(keep) if np.asarray(keep).dtype == bool else np.asarray(keep, dtype=np.int64)
        remap = np.full(self.node_count, -1, dtype=np.int64)
        remap[idx] = np.arange(len(idx))
        par = self.parents[idx]
        new_par = np.where(par >= 0, remap[np.clip(par, 0, None)], -1)
        return SlimModel(
            self.centers[idx], self.radii[idx], self.degrees[idx], self.coeffs[idx],
            new_par, self.errors[idx], self.oriented, copy.deepcopy(self.metadata),
            None if self.colors is None else self.colors[idx],
        )

    def copy(self) -> "SlimModel":
        return SlimModel(
            self.centers.copy(), self.radii.copy(), self.degrees.copy(), self.coeffs.copy(),
            self.parents.copy(), self.errors.copy(), self.oriented, copy.deepcopy(self.metadata),
            None if self.colors is None else self.colors.copy(),
        )

    def transformed(self, scale: float, offset: np.ndarray) -> "SlimModel":
        """x -> scale * x + offset (uniform scale keeps every primitive exact:
        the local radius-scaled polynomial does not change)."""
        if not (np.isfinite(scale) and scale > 0):
            raise SlimValidationError(f"transform scale must be finite and > 0, got {scale!r}")
        out = self.copy()
        out.centers = self.centers * scale + np.asarray(offset, dtype=np.float64)
        out.radii = self.radii * scale
        out.errors = self.errors * scale
        return out

    # ------------------------------------------------------------ validation
    def validate(self) -> "SlimModel":
        """Raise SlimValidationError naming the node and field of the first
        problem; return self when the model is consistent."""
        n = self.node_count
        _check_shape("centers", self.centers, (n, 3))
        _check_shape("radii", self.radii, (n,))
        _check_shape("degrees", self.degrees, (n,))
        _check_shape("coeffs", self.coeffs, (n, N_MONOMIALS))
        _check_shape("parents", self.parents, (n,))
        _check_shape("errors", self.errors, (n,))
        for name in ("centers", "radii", "coeffs", "errors"):
            arr = getattr(self, name)
            bad = ~np.isfinite(arr)
            if bad.any():
                node = int(np.argwhere(bad)[0][0])
                raise SlimValidationError(f"node {node}: field '{name}' is not finite ({arr[node]!r})")
        bad = np.flatnonzero(self.radii <= 0)
        if bad.size:
            raise SlimValidationError(f"node {bad[0]}: field 'radii' must be > 0, got {self.radii[bad[0]]!r}")
        bad = np.flatnonzero(~np.isin(self.degrees, DEGREES))
        if bad.size:
            raise SlimValidationError(
                f"node {bad[0]}: field 'degrees' must be 1, 2 or 3, got {int(self.degrees[bad[0]])}")
        # One pass over the coefficients for both checks (a million-node
        # model is validated on every load, import and upload).
        nonzero = self.coeffs != 0
        beyond = [nonzero[:, N_COEFFS[deg]:].any(axis=1) for deg in DEGREES[:-1]]  # above degree 1, 2
        above = ((self.degrees == 1) & beyond[0]) | ((self.degrees == 2) & beyond[1])
        if above.any():
            node = int(np.flatnonzero(above)[0])
            raise SlimValidationError(
                f"node {node}: field 'coeffs' has non-zero terms above degree {int(self.degrees[node])}")
        zero = np.flatnonzero(~nonzero[:, 1:].any(axis=1))
        if zero.size:
            raise SlimValidationError(f"node {zero[0]}: field 'coeffs' has no non-constant term (no surface)")
        bad = np.flatnonzero(self.errors < 0)
        if bad.size:
            raise SlimValidationError(f"node {bad[0]}: field 'errors' must be >= 0")
        bad = np.flatnonzero((self.parents < -1) | (self.parents >= n))
        if bad.size:
            raise SlimValidationError(
                f"node {bad[0]}: field 'parents' = {int(self.parents[bad[0]])} is out of range [-1, {n - 1}]")
        self_loop = np.flatnonzero(self.parents == np.arange(n))
        if self_loop.size:
            raise SlimValidationError(f"node {self_loop[0]}: field 'parents' names the node itself")
        self._levels = _levels_from_parents(self.parents)  # raises on cycles
        if not isinstance(self.metadata, dict):
            raise SlimValidationError("metadata must be a dict")
        check_colors(self.colors, n)
        return self


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> None:
    if arr.shape != shape:
        raise SlimValidationError(f"field '{name}' has shape {arr.shape}, expected {shape}")


def _levels_from_parents(parents: np.ndarray) -> np.ndarray:
    """Depth of each node by pointer jumping; raises on a parent cycle."""
    n = len(parents)
    if n == 0:
        return np.zeros(0, dtype=np.int32)
    if np.any((parents < -1) | (parents >= n)):
        raise SlimValidationError("field 'parents' has out-of-range entries")
    anc = parents.astype(np.int64).copy()
    depth = (anc >= 0).astype(np.int64)
    # After k rounds, anc[i] is the 2^k-th ancestor and depth counts the hops.
    for _ in range(64):
        live = anc >= 0
        if not live.any():
            return depth.astype(np.int32)
        nxt = anc[np.clip(anc, 0, None)]
        hop = depth[np.clip(anc, 0, None)]
        depth = np.where(live, depth + hop, depth)
        anc = np.where(live, nxt, anc)
        if np.any(depth > n):
            break
    node = int(np.flatnonzero(anc >= 0)[0]) if np.any(anc >= 0) else 0
    raise SlimValidationError(f"node {node}: field 'parents' forms a cycle")
