"""Stage "fit": fit_points on hostile scans, the rendered result against
the true surface."""

from __future__ import annotations

import math

import numpy as np

from slim_addon.core.model import SlimModel
from slim_addon.core.render import raycast
from slim_addon.core.render.camera import Camera

from .. import shapes
from .base import Bound, Check, Env, Measurement, StabilityCase
from .metrics import buffer_garbage

FIT_TOLERANCE = 3e-3  # relative to the scan's diagonal
FIT_VIEWS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def _rendered_points(model: SlimModel, center, radius: float, size: int = 48):
    """Hit positions of orthographic reference renders from the six axis
    directions, and the NaN/Inf count of their buffers."""
    points, bad = [], 0
    for d in FIT_VIEWS:
        up = (0.0, 0.0, 1.0) if d[1] != 0 else (0.0, 1.0, 0.0)
        cam = Camera.framing(np.asarray(center, dtype=np.float64), 1.1 * radius, size, size,
                             projection="orthographic", direction=d, up=up)
        buffers = raycast.render(model, cam, dtype=np.float64)
        bad += buffer_garbage(buffers)
        points.append(buffers["position"][buffers["mask"]])
    return np.concatenate(points), bad


def measure_fit(points, normals, shape, clean, clean_normals, interior=None, **fit_kw) -> Measurement:
    """Fit, then measure the rendered surface against the true `shape`:
    distance_worst (rendered pixels from six views, / the true diagonal),
    `holes` (share of clean true points, `interior` ones if given, with no
    rendered surface within 4 tolerances along their normal), `growth`
    (model diagonal / true diagonal: outliers must not inflate it)."""
    from slim_addon.core.fit import fit_points
    from slim_addon.core.fit.metrics import surface_distances

    lo, hi = clean.min(axis=0), clean.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    model = fit_points(points, normals, tolerance=fit_kw.pop("tolerance", FIT_TOLERANCE), **fit_kw)
    rendered, bad = _rendered_points(model, 0.5 * (lo + hi), 0.5 * diag)
    m = Measurement(covered=len(rendered), nan_count=bad + int(np.count_nonzero(~np.isfinite(model.coeffs))))
    if len(rendered):
        dist = shape.distance(rendered) / diag
        m.distance_worst = float(dist.max())
        m.extra["distance_p99"] = float(np.percentile(dist, 99))
    tol = float(model.metadata.get("fit", {}).get("tolerance", FIT_TOLERANCE * diag))
    sel = slice(None) if interior is None else interior
    found = surface_distances(model, clean[sel], clean_normals[sel], tol)
    m.extra["holes"] = float(np.mean(~(found <= 4 * tol)))
    m.extra["growth"] = model.diagonal() / diag
    m.extra["nodes"] = model.node_count
    return m


def _sphere_scan(n: int, noise: float = 0.0, seed: int = 1):
    return shapes.sample_scan(shapes.Sphere(), n, noise=noise, seed=seed)


def _fit_sphere_case(name, description, bound, make, **fit_kw) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        pts, nrm = make()
        clean, clean_n = _sphere_scan(400, seed=99)
        return measure_fit(pts, nrm, shapes.Sphere(), clean, clean_n, **dict(fit_kw))
    return StabilityCase(name, "fit", description, bound, measure)


def _fit_plane_case() -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        patch = shapes.PlanePatches([((-1.0, -1.0, 0.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0))])
        pts, nrm = shapes.sample_scan(patch, 1200, seed=4)
        clean, clean_n = shapes.sample_scan(patch, 400, seed=98)
        interior = np.all(np.abs(clean[:, :2]) < 0.8, axis=1)
        return measure_fit(pts, nrm, patch, clean, clean_n, interior=interior)
    # Two of the six views see the square: fewer pixels. Past an open
    # boundary the surface may reach about one point spacing beyond the
    # last samples (the fitter's coverage allowance is 0.6 of the 5th
    # neighbour's distance): sqrt(4 / 1200) = 0.058 = 0.02 of the diagonal.
    spacing = math.sqrt(4.0 / 1200) / math.sqrt(8.0)
    return StabilityCase("fit: coplanar points", "fit", "1200 points on a 2 x 2 square (an open, flat scan)",
                         Bound(distance=4 * FIT_TOLERANCE + spacing, min_covered=300, checks=FIT_CHECKS,
                               info=FIT_BOUND.info), measure)


def _fit_error_case(name, description, make, error) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        from slim_addon.core.fit import fit_points

        pts, nrm = make()
        model = fit_points(pts, nrm, tolerance=FIT_TOLERANCE)
        m = Measurement(covered=model.node_count, nan_count=int(np.count_nonzero(~np.isfinite(model.coeffs))))
        m.extra["nodes"] = model.node_count
        return m
    return StabilityCase(name, "fit", description, Bound(error=error), measure)


def _uneven_sphere():
    pts, nrm = _sphere_scan(30000, seed=3)
    cap = pts[:, 2] > 0.8  # 10 % of the area
    keep = np.r_[np.flatnonzero(cap)[:2000], np.flatnonzero(~cap)[:200]]
    return pts[keep], nrm[keep]


def _outlier_sphere():
    pts, nrm = _sphere_scan(1000)
    rng = np.random.default_rng(5)
    far = rng.normal(size=(10, 3))
    far *= 100 * 2 * math.sqrt(3) / np.linalg.norm(far, axis=1, keepdims=True)  # 100 x the diagonal away
    return np.concatenate([pts, far]), np.concatenate([nrm, rng.normal(size=(10, 3))])


def _flipped_sphere(share: float):
    pts, nrm = _sphere_scan(1000)
    flip = np.random.default_rng(6).random(len(pts)) < share
    return pts, np.where(flip[:, None], -nrm, nrm)


# Closed surfaces must stay closed, within a few tolerances of the truth,
# and far outliers must not inflate the supports (an open flat scan's
# supports already double its box diagonal).
FIT_CHECKS = (Check("holes", "<=", 0.01), Check("growth", "<=", 3.0))
FIT_BOUND = Bound(distance=4 * FIT_TOLERANCE, min_covered=1000, checks=FIT_CHECKS, info=("distance_p99", "nodes"))


def _fit_cases() -> list[StabilityCase]:
    noise = 0.1 * math.sqrt(4 * math.pi / 1000)  # 10 % of the mean point spacing
    noisy = Bound(distance=4 * FIT_TOLERANCE + 4 * noise / (2 * math.sqrt(3)), min_covered=1000,
                  checks=FIT_CHECKS, info=FIT_BOUND.info)
    return [
        _fit_sphere_case("fit: sphere, clean", "1000 exact points and normals on the unit sphere", FIT_BOUND,
                         lambda: _sphere_scan(1000)),
        _fit_plane_case(),
        _fit_error_case("fit: collinear points", "100 points on a line: a clean error, no model",
                        lambda: (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), None), "collinear"),
        _fit_sphere_case("fit: duplicated points", "every point of the clean sphere three times", FIT_BOUND,
                         lambda: tuple(np.concatenate([a] * 3) for a in _sphere_scan(1000))),
        StabilityCase("fit: 5 points", "fit", "5 points on the sphere: a clean error or a model without NaN",
                      Bound(min_covered=0, accept_error="SlimInputError"),
                      lambda env, bound: _fit_small(5)),
        _fit_sphere_case("fit: 10% noise", "Gaussian noise of 10 % of the point spacing (4 sigma allowed)",
                         noisy, lambda: _sphere_scan(1000, noise=noise, seed=2)),
        _fit_sphere_case("fit: wildly uneven density", "2000 points on 10 % of the sphere, 200 on the rest",
                         Bound(distance=6 * FIT_TOLERANCE, min_covered=1000, checks=FIT_CHECKS,
                               info=FIT_BOUND.info), _uneven_sphere),
        _fit_sphere_case("fit: outliers 100x the model size away", "1 % of the points 100 diagonals away",
                         FIT_BOUND, _outlier_sphere),
        _fit_sphere_case("fit: normals missing", "estimated from the points", FIT_BOUND,
                         lambda: (_sphere_scan(1000)[0], None)),
        _fit_sphere_case("fit: normals all flipped", "every given normal points inwards", FIT_BOUND,
                         lambda: _flipped_sphere(1.0)),
        _fit_sphere_case("fit: 30% of the normals flipped", "random normals point inwards", FIT_BOUND,
                         lambda: _flipped_sphere(0.3)),
    ]


def _fit_small(n: int) -> Measurement:
    from slim_addon.core.fit import fit_points

    pts, nrm = _sphere_scan(n)
    model = fit_points(pts, nrm, tolerance=FIT_TOLERANCE)
    rendered, bad = _rendered_points(model, (0, 0, 0), 1.0, size=24)
    m = Measurement(covered=len(rendered), nan_count=bad + int(np.count_nonzero(~np.isfinite(model.coeffs))))
    m.extra["nodes"] = model.node_count
    return m
