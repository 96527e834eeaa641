"""The one Newton projector onto a zero set, vectorised over rows.

    x <- x - f grad f / |grad f|^2

moves a point onto f = 0 along the gradient (quadratically near a regular
zero).  Every caller projecting onto a node's own polynomial or onto the
blended field uses this loop; what differs is theirs to say, as arguments:
the stopping `tolerance` on the first-order distance |f| / |grad f| (in the
units of x), the step budget, an optional cap on each step's length and an
optional support ball |x| < support_radius (local coordinates) that a
converged point must lie in.

A row stops as soon as its distance is within the tolerance: converged if
it is inside the support ball (a node's polynomial means nothing outside
it), not converged otherwise; rows may pass outside the ball on the way.
It also stops, not converged, when it cannot go on: f or grad f is not
finite, the caller's `jet` reports it invalid (e.g. outside every support
of a field), or |grad f| is not above `min_gradient`.  After `steps` steps
the last positions are checked once more (steps + 1 evaluations).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .polynomial import coefficient_columns, evaluate_jet

# |grad f|^2 below this is treated as zero: no finite step is meaningful.
_TINY_GRADIENT2 = 1e-300

# jet(points (K, 3), rows (K,)) -> (f (K,), grad f (K, 3), valid (K,) bool or None);
# rows are the indices of the points in the caller's array (for per-row data).
Jet = Callable[[np.ndarray, np.ndarray], tuple]


def newton_project(jet: Jet, x: np.ndarray, *, tolerance: float, steps: int, max_step=None,
                   support_radius: float | None = None, min_gradient: float = 0.0, polish: bool = False):
    """Project rows x (R, 3) onto jet's zero set; returns (points (R, 3),
    converged (R,) bool).

    tolerance: a row converges where |f| <= tolerance |grad f|.
    min_gradient: a row whose |grad f| is not above this stops, unconverged
        (grad f too small for a meaningful step or normal).
    steps: the most Newton steps per row (steps + 1 evaluations).
    max_step: None, or a length (scalar or per row) no step may exceed:
        longer steps are shortened along their direction.
    support_radius: None, or the radius of the ball |x| < support_radius
        (local coordinates) a converged row must end inside.
    polish: a row within the tolerance takes one more Newton step (within
        the budget) and converges where it is still within it there: near a
        regular zero that squares its distance, down to round-off, for one
        evaluation (what a truth oracle measuring round-off-level errors
        wants; the tolerance alone bounds the distance otherwise)."""
    x = np.array(x, dtype=np.float64).reshape(-1, 3)
    converged = np.zeros(len(x), dtype=bool)
    cap = None if max_step is None else np.broadcast_to(np.asarray(max_step, dtype=np.float64), (len(x),))
    floor = max(float(min_gradient) ** 2, _TINY_GRADIENT2)
    polished = np.zeros(len(x), dtype=bool)
    live = np.arange(len(x))
    for step_index in range(steps + 1):
        if live.size == 0:
            break
        points = x[live]
        f, grad, valid = jet(points, live)
        gg = np.einsum("ij,ij->i", grad, grad)
        with np.errstate(invalid="ignore"):
            good = np.isfinite(f) & np.isfinite(gg) & (gg > floor)
            if valid is not None:
                good &= valid
            settled = good & (np.abs(f) <= tolerance * np.sqrt(gg))
        final = settled & polished[live] if polish and step_index < steps else settled
        polished[live[settled]] = True
        if support_radius is not None:
            inside = np.einsum("ij,ij->i", points, points) < support_radius * support_radius
            converged[live[final & inside]] = True
        else:
            converged[live[final]] = True
        keep = good & ~final
        if step_index == steps or not keep.any():
            break
        live, f, grad, gg = live[keep], f[keep], grad[keep], gg[keep]
        step = (f / gg)[:, None] * grad
        if cap is not None:
            length = np.sqrt(np.einsum("ij,ij->i", step, step))
            limit = cap[live]
            step *= np.where(length > limit, limit / np.maximum(length, 1e-300), 1.0)[:, None]
        x[live] -= step
    return x, converged


def project_local(coeffs: np.ndarray, u: np.ndarray, *, tolerance: float, steps: int,
                  owner: np.ndarray | None = None, support_radius: float | None = None,
                  min_gradient: float = 0.0, max_step=None, polish: bool = False):
    """newton_project onto each row's own node polynomial g (local units).

    coeffs: (N, 20) node coefficients; owner: (R,) the node of each row of
    u (R, 3) (default: row i is node i).  The kernel reads trimmed per-node
    columns, so quadric-only sets never form cubic terms."""
    u = np.asarray(u, dtype=np.float64).reshape(-1, 3)
    owner = np.arange(len(u)) if owner is None else np.asarray(owner, dtype=np.int64).reshape(-1)
    # The columns in use as one contiguous (C, N) block: each Newton step
    # gathers its rows' coefficients with one take, not one per column.
    columns = np.ascontiguousarray(np.stack(coefficient_columns(np.asarray(coeffs, dtype=np.float64))))

    def jet(points, rows):
        j = evaluate_jet(list(np.take(columns, owner[rows], axis=1)), points, order=1)
        return j.value, j.gradient, None

    return newton_project(jet, u, tolerance=tolerance, steps=steps, max_step=max_step,
                          support_radius=support_radius, min_gradient=min_gradient, polish=polish)
