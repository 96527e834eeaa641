"""Replace cubic nodes by their best quadrics, and measure what that moves.

The authors' viewer (and .slim2t) holds quadrics only.  `reduce_cubics`
replaces each cubic node's g by the quadric q that fits it best on its
support, all cubic nodes at once:

    q = argmin  sum_s w_s (g(u_s) - q(u_s))^2

over a fixed lattice u_s of the unit ball (local, radius-scaled coordinates,
so one lattice and one (S, 10) design matrix serve every node), with weights
that favour the zero set, the surface the viewer draws, over the far field:

    w_s = FLOOR + exp(-(d_g / BAND)^2) + exp(-(d_q / BAND)^2)

d_g and d_q being the first-order distances |g| / |grad g| and |q| / |grad q|
to the cubic's and the current quadric's zero sets.  The first fit uses d_g
only; each reweighting pass adds d_q, so a stray sheet of the quadric's zero
set far from the cubic's is pulled away.  One batched normal-equations solve
(N, 10, 10) per pass, in chunks of nodes to bound memory.

What it moved is sampled, not assumed: points of the cubic's zero set inside
the support (error_samples() Newton-projected onto g) are projected onto q,
and points of q's zero set inside the support onto g (projection.project_local);
the distance, times the node radius, is in model units.  Both directions
count: the first sees surface lost, the second surface added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .polynomial import monomial_basis, monomial_gradient_basis
from .projection import project_local
from .slim_model import SlimModel

# The lattice: points of a LATTICE_STEPS^3 grid over [-1, 1]^3 inside the
# unit ball (1,393 points), 0.14 local units apart, so the band of
# half-width BAND around a zero set holds hundreds of them.
LATTICE_STEPS = 15
# Half-width of the favoured band around the zero sets, local units (the
# support radius is 1): wide enough to fix the gradient across the surface,
# narrow enough that the far field does not trade against it.
BAND = 0.15
# Weight of every lattice point: keeps the system regular where a node's
# zero set covers little of its ball, and the sign of the far field right.
FLOOR = 0.002
# Reweighting passes after the first fit (each adds the quadric's own band).
PASSES = 2
# Nodes per batched solve: bounds temporaries to about CHUNK x lattice floats.
CHUNK = 256
# Error sampling starts from a coarser lattice (9 steps, ~250 points 0.25
# apart) plus RIM_POINTS points on the sphere of radius RIM: the zero sets
# part most at the support's rim, which a lattice alone undersamples.  On the
# 246 cubic leaves of a 7,440-node torus-scan fit this finds 97% of the max
# of a 21-step lattice + 1,500 rim points (every leaf at least 89% of its
# own), where an 11-step lattice alone found 69% (and a 15-step one 89%)
# at comparable or higher cost.
ERROR_LATTICE_STEPS = 9
RIM_POINTS = 300
RIM = 0.98
# Error sampling: lattice points are Newton-projected in local units to this
# first-order distance, in at most this many steps of at most MAX_STEP.
PROJECTION_TOLERANCE = 1e-9
PROJECTION_STEPS = 30
MAX_STEP = 0.25
# A point is matched when its projection converges within this many support
# radii of the node centre (a zero set's point just outside the ball still
# measures the distance; a far one means there is no surface near).
MATCH_RADIUS = 1.5


@dataclass(frozen=True)
class ReductionReport:
    """What replacing cubic nodes by quadrics did.

    nodes: how many cubic nodes were replaced, leaves: how many of them are
    leaves (what a full-detail render draws; inner nodes show only in LOD
    cuts).  max_distance / worst_node: the largest sampled distance between
    a replaced leaf's cubic and quadric zero sets inside its support, model
    units, and that leaf (0.0 / -1 without replaced leaves);
    inner_max_distance / inner_worst_node: the same over replaced inner
    nodes.  tolerance: what the `*_tolerances` figures count in (the fit
    tolerance; None when the model has none).  samples: zero-set points
    measured; unmatched: those whose projection found no zero set of the
    other polynomial within MATCH_RADIUS support radii (not in the maxima)."""

    nodes: int
    leaves: int
    max_distance: float
    worst_node: int
    inner_max_distance: float
    inner_worst_node: int
    tolerance: float | None
    samples: int
    unmatched: int

    @property
    def max_tolerances(self) -> float | None:
        return None if not self.tolerance else self.max_distance / self.tolerance

    @property
    def inner_max_tolerances(self) -> float | None:
        return None if not self.tolerance else self.inner_max_distance / self.tolerance

    def summary(self) -> str:
        """One line for an operator report or the CLI."""
        if self.nodes == 0:
            return "no cubic nodes: nothing reduced"

        def figure(distance, tolerances, node):
            text = f"{distance:.3g} model units"
            if tolerances is not None:
                text += f" ({tolerances:.3g} tolerances)"
            return text + f" at node {node}"

        parts = [f"replaced {self.nodes} cubic node(s) by quadrics"]
        if self.leaves:
            parts.append(f"largest added error on the {self.leaves} leaves "
                         + figure(self.max_distance, self.max_tolerances, self.worst_node))
        if self.nodes > self.leaves:
            parts.append(f"on the {self.nodes - self.leaves} inner (LOD) nodes "
                         + figure(self.inner_max_distance, self.inner_max_tolerances, self.inner_worst_node))
        text = ": ".join(parts[:2]) + "".join(f", {p}" for p in parts[2:])
        if self.unmatched:
            text += (f"; {self.unmatched} of {self.samples} sampled surface points found no matching "
                     f"surface within {MATCH_RADIUS:g} support radii")
        return text


def unit_ball_lattice(steps: int = LATTICE_STEPS) -> np.ndarray:
    """The grid points of [-1, 1]^3 (steps per axis) inside the unit ball, (S, 3)."""
    t = np.linspace(-1.0, 1.0, steps)
    grid = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid[np.einsum("ij,ij->i", grid, grid) < 1.0]


def error_samples() -> np.ndarray:
    """The starting points of the error sampling (local units), (S, 3): the
    coarse lattice and a golden-angle spiral of RIM_POINTS at radius RIM."""
    i = np.arange(RIM_POINTS) + 0.5
    z = 1.0 - 2.0 * i / RIM_POINTS
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    rho = np.sqrt(1.0 - z * z)
    rim = RIM * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    return np.concatenate([unit_ball_lattice(ERROR_LATTICE_STEPS), rim])


def best_quadrics(cubics: np.ndarray, lattice: np.ndarray | None = None, progress=None) -> np.ndarray:
    """The zero-set-weighted least-squares quadric of each cubic row
    (N, 20) over the unit ball: (N, 20), zero past index 9.  progress:
    None or progress(fraction) after each chunk of nodes."""
    cubics = np.asarray(cubics, dtype=np.float64).reshape(-1, 20)
    u = unit_ball_lattice() if lattice is None else np.asarray(lattice, dtype=np.float64)
    # Design matrices of the value and the gradient at the lattice: every
    # field and gradient below is one matrix product with them.
    basis = monomial_basis(u)  # (S, 20)
    grad_basis = np.moveaxis(monomial_gradient_basis(u), 1, 0)  # (3, S, 20)
    out = np.zeros_like(cubics)
    for start in range(0, len(cubics), CHUNK):
        k = cubics[start:start + CHUNK]
        g, dg = _values_and_distances(k, basis, grad_basis)
        w = FLOOR + np.exp(-(dg / BAND) ** 2)
        q = _weighted_solve(basis[:, :10], w, g)
        for _ in range(PASSES):
            _, dq = _values_and_distances(q, basis[:, :10], grad_basis[:, :, :10])
            q = _weighted_solve(basis[:, :10], w + np.exp(-(dq / BAND) ** 2), g)
        out[start:start + CHUNK, :10] = q
        if progress is not None:
            progress(min(start + CHUNK, len(cubics)) / len(cubics))
    return out


def _values_and_distances(k: np.ndarray, basis: np.ndarray, grad_basis: np.ndarray):
    """Rows k (N, C) at the lattice of basis (S, C), grad_basis (3, S, C):
    g (N, S) and the first-order distance |g| / |grad g| (local units)."""
    g = k @ basis.T
    norm2 = sum((k @ grad_basis[axis].T) ** 2 for axis in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.where(norm2 > 0, np.abs(g) / np.sqrt(norm2), np.inf)
    return g, dist


def _weighted_solve(basis: np.ndarray, w: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Batched normal equations (B^T W B) q = B^T W g, (N, 10): two matrix
    products over the lattice (w @ the per-point outer products, (w g) @ B)
    and one batched solve."""
    outer = (basis[:, :, None] * basis[:, None, :]).reshape(len(basis), 100)
    normal = (w @ outer).reshape(-1, 10, 10)
    rhs = (w * g) @ basis
    # The lattice spans every quadric, so `normal` is positive definite; the
    # ridge only guards round-off.
    normal += 1e-12 * np.trace(normal, axis1=1, axis2=2)[:, None, None] * np.eye(10)
    return np.linalg.solve(normal, rhs[..., None])[..., 0]


def zero_set_distance(a: np.ndarray, b: np.ndarray, lattice: np.ndarray | None = None, progress=None):
    """Sampled distance from rows a's zero sets inside the unit ball to rows
    b's (local units): the points of `lattice` (default error_samples())
    projected onto a (converged inside the ball), then onto b.  Returns (per-row max distance (N,), matched points
    per row (N,), sampled points per row (N,)).  progress: None or
    progress(fraction) after each chunk of rows."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 20)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 20)
    u = error_samples() if lattice is None else np.asarray(lattice, dtype=np.float64)
    n, s = len(a), len(u)
    worst = np.zeros(n)
    matched = np.zeros(n, dtype=np.int64)
    sampled = np.zeros(n, dtype=np.int64)
    for start in range(0, n, CHUNK):
        stop = min(start + CHUNK, n)
        owner = np.repeat(np.arange(start, stop), s)
        start_points = np.tile(u, (stop - start, 1))
        on_a, ok = project_local(a, start_points, owner=owner, tolerance=PROJECTION_TOLERANCE,
                                 steps=PROJECTION_STEPS, support_radius=1.0, max_step=MAX_STEP)
        on_a, owner = on_a[ok], owner[ok]
        on_b, hit = project_local(b, on_a, owner=owner, tolerance=PROJECTION_TOLERANCE,
                                  steps=PROJECTION_STEPS, support_radius=MATCH_RADIUS, max_step=MAX_STEP)
        dist = np.linalg.norm(on_b - on_a, axis=1)
        np.add.at(sampled, owner, 1)
        np.add.at(matched, owner[hit], 1)
        np.maximum.at(worst, owner[hit], dist[hit])
        if progress is not None:
            progress(stop / n)
    return worst, matched, sampled


def reduce_cubics(model: SlimModel, tolerance: float | None = None,
                  progress=None) -> tuple[SlimModel, ReductionReport]:
    """A copy of `model` with every cubic node replaced by its best quadric
    (degree 2; parents, supports and errors unchanged), and the report of
    what that moved.  tolerance: what max_tolerances counts in; default the
    model's fit tolerance (metadata["fit"]["tolerance"]), if any.
    progress: None or progress(fraction, message), as api.fit's (raising
    in it, e.g. SlimCancelled, stops the work and changes nothing)."""
    model.validate()
    if tolerance is None:
        fit = model.metadata.get("fit") if isinstance(model.metadata.get("fit"), dict) else {}
        value = fit.get("tolerance")
        tolerance = float(value) if isinstance(value, (int, float)) and value > 0 else None
    out = model.copy()
    cubic = np.flatnonzero(model.degrees == 3)
    if cubic.size == 0:
        return out, ReductionReport(0, 0, 0.0, -1, 0.0, -1, tolerance, 0, 0)
    stage = _stages(progress, ((0.1, "fitting quadrics"), (0.45, "measuring surface lost"),
                               (0.45, "measuring surface added")))
    cubic_coeffs = model.coeffs[cubic]
    quadric_coeffs = best_quadrics(cubic_coeffs, progress=next(stage))
    out.coeffs[cubic] = quadric_coeffs
    out.degrees[cubic] = 2
    lost, matched_lost, sampled_lost = zero_set_distance(cubic_coeffs, quadric_coeffs, progress=next(stage))
    added, matched_added, sampled_added = zero_set_distance(quadric_coeffs, cubic_coeffs, progress=next(stage))
    per_node = np.maximum(lost, added) * model.radii[cubic]
    leaf = model.is_leaf[cubic]
    worst_leaf, worst_inner = _worst(per_node, cubic, leaf), _worst(per_node, cubic, ~leaf)
    samples = int(sampled_lost.sum() + sampled_added.sum())
    unmatched = samples - int(matched_lost.sum() + matched_added.sum())
    out.validate()
    return out, ReductionReport(int(cubic.size), int(leaf.sum()), *worst_leaf, *worst_inner, tolerance,
                                samples, unmatched)


def _stages(progress, stages):
    """One progress(fraction) per (weight, message) stage, mapping its 0..1
    onto the caller's progress(fraction, message); None without progress."""
    done = 0.0
    for weight, message in stages:
        if progress is None:
            yield None
            continue

        def report(fraction, base=done, weight=weight, message=message):
            progress(base + weight * fraction, f"Reduce cubics: {message}")

        report(0.0)
        yield report
        done += weight


def _worst(per_node: np.ndarray, nodes: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    if not mask.any():
        return 0.0, -1
    i = int(np.argmax(np.where(mask, per_node, -np.inf)))
    return float(per_node[i]), int(nodes[i])
