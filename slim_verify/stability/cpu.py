"""Stage "cpu": the float64 reference ray caster against analytic truth
(render scenes), and the root solver swept over grazing, tangent and
clustered roots."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from slim_addon.core.model import SlimModel
from slim_addon.core.render import raycast
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.intersect import solve_ray_roots

from .. import shapes
from .base import IMAGE, Bound, Check, Env, Measurement, StabilityCase
from .metrics import angle_deg, compare_buffers
from .models import quadric_nodes
from .scenes import SceneFn, _reference, _scene
from .truth import QuadricSurface, truth_buffers


def cpu_render_case(name: str, description: str, bound: Bound, build: SceneFn) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        scene = _scene(env, name, build)
        got = _reference(env, name, scene)
        if scene.reference is not None:
            expected = raycast.render(scene.reference.model, scene.reference.camera, scene.reference.options,
                                      dtype=np.float64)
        else:
            expected = truth_buffers(scene.surface, scene.model, scene.camera, scene.options)
        m = compare_buffers(got, expected, scene.model.diagonal() if bound.diagonal else scene.length, bound)
        _, stats = raycast.render_with_stats(scene.model, scene.camera, scene.options, dtype=np.float64)
        hits = max(stats["hit_pixels"], 1)
        m.extra["blend_per_pixel"] = stats["blended_pairs"] / hits
        m.extra["weight_min"] = float(got["weight"][got["mask"]].min()) if got["mask"].any() else 0.0
        return m

    return StabilityCase(name, "cpu", description, bound, measure)


def _sphere_node(support: float = 1.25) -> SlimModel:
    """One node carrying the unit sphere |x|^2 = 1 exactly (support 1.25)."""
    return quadric_nodes(QuadricSurface.sphere((0, 0, 0), 1.0), np.zeros((1, 3)), support)


def _trace(model: SlimModel, o: np.ndarray, d: np.ndarray, cull: bool):
    n = len(o)
    return raycast.trace_pairs(model, o, d, 0.0, np.inf, np.arange(n), np.zeros(n, np.int64), cull)


def _nearest_truth(surface, o, d, cull: bool) -> np.ndarray:
    t, slope = surface.roots(o, d)
    with np.errstate(invalid="ignore"):
        ok = (t >= 0) & ((slope <= 0) if cull else True)
    return np.where(ok, t, np.inf).min(axis=1).astype(np.float64)


def measure_grazing(env: Env, bound: Bound) -> Measurement:
    """Rays passing the unit sphere at 1 - delta of its radius, delta from
    1e-2 down to 1e-14 (both roots within 1.4e-7 of the tangent point at
    the end), random directions: the entering root against extended
    precision, in units of the radius."""
    rng = np.random.default_rng(8)
    deltas = np.repeat(10.0 ** -np.arange(2, 15), 200)
    d = rng.normal(size=(len(deltas), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    side = np.cross(d, rng.normal(size=(len(deltas), 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    o = (1.0 - deltas)[:, None] * side - 3.0 * d
    model, surface = _sphere_node(), QuadricSurface.sphere((0, 0, 0), 1.0)
    hits = _trace(model, o, d, cull=True)
    truth = _nearest_truth(surface, o, d, cull=True)
    both = hits.hit & np.isfinite(truth)
    m = Measurement(covered=len(o), nan_count=_ray_garbage(hits))
    m.distance_worst = float(np.abs(hits.t[both] - truth[both]).max()) if both.any() else math.nan
    m.normal_worst = float(angle_deg(hits.normal[both], surface.normals(hits.position[both])).max())
    m.extra["found"] = float(np.mean(hits.hit == np.isfinite(truth)))
    return m


def measure_tangent(env: Env, bound: Bound) -> Measurement:
    """Rays exactly tangent to a sphere of radius 2 in a support of radius 4
    (g = |u|^2 - 1/4: every number dyadic): p has an exact double root,
    which must be found at the tangent point."""
    model = quadric_nodes(QuadricSurface.sphere((0, 0, 0), 2.0), np.zeros((1, 3)), 4.0)
    axes = np.eye(3)
    o, d, touch = [], [], []
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            for sign in (1.0, -1.0):
                for direction in (1.0, -1.0):
                    p = 2.0 * sign * axes[i]
                    o.append(p - 4.0 * direction * axes[j])
                    d.append(direction * axes[j])
                    touch.append(p)
    o, d, touch = np.array(o), np.array(d), np.array(touch)
    hits = _trace(model, o, d, cull=True)
    m = Measurement(covered=len(o), nan_count=_ray_garbage(hits))
    m.extra["found"] = float(hits.hit.mean())
    if hits.hit.any():
        m.distance_worst = float(np.abs(hits.position[hits.hit] - touch[hits.hit]).max() / 2.0)
        m.normal_worst = float(angle_deg(hits.normal[hits.hit], touch[hits.hit] / 2.0).max())
    return m


def measure_cubic_double_root(env: Env, bound: Bound) -> Measurement:
    """p(s) = k (s - a)^2 (s - b), a and b in [-0.8, 0.8] at least 1e-2
    apart: the simple root must always be found (error ~ eps / (a - b)^2).
    The double root is ill-posed: the float64 coefficients are the exact
    cubic rounded, and that rounded cubic keeps a real root pair near a only
    when its discriminant is >= 0 (about half the time; decided here in
    exact rational arithmetic): no float64 solver can promise more.
    Reported: `double_found` (any root within 1e-6 of a), `real_pair` (the
    share whose stored cubic has the pair), `double_found_real` (found among
    those) and `double_error` (the worst found one, ~sqrt(eps))."""
    rng = np.random.default_rng(9)
    n = 20000
    a, b = rng.uniform(-0.8, 0.8, n), rng.uniform(-0.8, 0.8, n)
    keep = np.abs(a - b) > 1e-2
    a, b = a[keep], b[keep]
    k = rng.uniform(0.3, 3.0, len(a)) * rng.choice([-1.0, 1.0], len(a))
    p = np.stack([-a * a * b, a * a + 2 * a * b, -(2 * a + b), np.ones(len(a))], axis=1) * k[:, None]
    roots = solve_ray_roots(p, np.ones(len(a)))
    simple = np.nanmin(np.abs(roots - b[:, None]), axis=1)
    double = np.nanmin(np.abs(roots - a[:, None]), axis=1)
    found = double < 1e-6
    real_pair = stored_cubic_discriminant(p) >= 0  # the stored cubic has three real roots
    m = Measurement(covered=len(a), nan_count=0)
    m.distance_worst = float(np.max(simple))
    m.extra["simple_found"] = float(np.mean(np.isfinite(simple) & (simple < 1e-6)))
    m.extra["double_error"] = float(double[found].max()) if found.any() else math.nan
    m.extra["double_found"] = float(found.mean())
    m.extra["real_pair"] = float(real_pair.mean())
    m.extra["double_found_real"] = float(found[real_pair].mean()) if real_pair.any() else math.nan
    return m


def stored_cubic_discriminant(p: np.ndarray) -> np.ndarray:
    """The discriminant of p0 + p1 s + p2 s^2 + p3 s^3 for float64 rows
    (R, 4), exactly (Fractions: every float64 is one), as Fractions (R,)."""
    q = np.vectorize(Fraction, otypes=[object])(p)
    d, c, b, a = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return 18 * a * b * c * d - 4 * b ** 3 * d + b * b * c * c - 4 * a * c ** 3 - 27 * a * a * d * d


def measure_cubic_clusters(env: Env, bound: Bound) -> Measurement:
    """Cubics with three roots a, a + delta, a + 2 delta inside [-1, 1],
    delta from 1e-1 to 1e-3: all three found; the error is bounded by the
    problem's conditioning eps / delta^2 (reported as worst error x delta^2)."""
    rng = np.random.default_rng(10)
    deltas = np.repeat([1e-1, 1e-2, 1e-3], 4000)
    a0 = rng.uniform(-0.7, 0.5, len(deltas))
    rts = np.stack([a0, a0 + deltas, a0 + 2 * deltas], axis=1)
    s1, s3 = rts.sum(axis=1), rts.prod(axis=1)
    s2 = rts[:, 0] * rts[:, 1] + rts[:, 1] * rts[:, 2] + rts[:, 0] * rts[:, 2]
    p = np.stack([-s3, s2, -s1, np.ones(len(deltas))], axis=1)
    roots = solve_ray_roots(p, np.ones(len(deltas)))
    three = np.all(np.isfinite(roots), axis=1)
    err = np.abs(roots - rts).max(axis=1)
    m = Measurement(covered=len(deltas), nan_count=0)
    m.distance_worst = float(np.max(np.where(three, err, np.inf)))
    m.extra["all_three_found"] = float(three.mean())
    m.extra["error_x_delta2"] = float(np.max(np.where(three, err * deltas ** 2, np.inf)))
    return m


def _ray_garbage(hits) -> int:
    bad = sum(int(np.count_nonzero(~np.isfinite(a))) for a in (hits.position, hits.normal, hits.weight))
    bad += int(np.count_nonzero(~np.isfinite(hits.t[hits.hit])))
    return bad


def measure_lod_clip_range(env: Env, bound: Bound) -> Measurement:
    """LOD cuts (core/lod.py, on and off) of a hierarchical sphere for
    perspective clip ranges up to far / near = 1e19 must equal the cut of
    an ordinary range: the far plane read from such a matrix degenerates."""
    from slim_addon.core.lod.cut import LodSettings, lod_cut

    model = shapes.sphere(n_nodes=200, levels=3)
    same, total = [], 0
    for enabled in (True, False):
        base = lod_cut(model, Camera(eye=(0.0, 0.0, 3.0), near=0.1, far=100.0, width=IMAGE, height=IMAGE),
                       LodSettings(enabled=enabled)).node_ids
        for near, far in ((1e-4, 1e12), (1e-4, 1e13), (1e-6, 1e13)):
            cam = Camera(eye=(0.0, 0.0, 3.0), near=near, far=far, width=IMAGE, height=IMAGE)
            ids = lod_cut(model, cam, LodSettings(enabled=enabled)).node_ids
            same.append(np.array_equal(np.sort(ids), np.sort(base)))
            total += len(ids)
    m = Measurement(covered=total)
    m.extra["same_cut"] = float(np.mean(same))
    return m


def _solver_cases() -> list[StabilityCase]:
    return [
        StabilityCase("grazing rays 1 - 1e-2 .. 1 - 1e-14 of the radius", "cpu",
                      "2600 rays near tangency to one exact sphere node, entering root vs extended precision",
                      Bound(distance=1e-8, normal_deg=1e-5, checks=(Check("found", ">=", 0.995),)),
                      measure_grazing),
        StabilityCase("exact tangent rays (double roots)", "cpu",
                      "dyadic rays tangent to a sphere node: the double root at the tangent point",
                      Bound(distance=0.0, normal_deg=0.0, checks=(Check("found", "==", 1.0),)), measure_tangent),
        StabilityCase("cubic double root + simple root", "cpu",
                      "p = k (s-a)^2 (s-b): simple root always; the double root within sqrt(eps) when "
                      "found, found for nearly every stored cubic that still has it (about half do)",
                      # The floors sit under the measured 0.947 and 0.619 (docs/STABILITY.md):
                      # the misses among real pairs are pairs closer than float64 can evaluate
                      # p at its critical point; double_found >= 0.5 because the stored cubics
                      # keep a real pair 50.3 % of the time (the solver also accepts some
                      # near-tangent complex pairs).
                      Bound(distance=1e-9, checks=(Check("simple_found", "==", 1.0),
                                                   Check("double_error", "<=", 1e-6),
                                                   Check("double_found_real", ">=", 0.9),
                                                   Check("double_found", ">=", 0.5)),
                            info=("real_pair",)),
                      measure_cubic_double_root),
        StabilityCase("cubic three close roots", "cpu",
                      "roots a, a+delta, a+2 delta (delta 1e-1..1e-3) all found, within the conditioning",
                      Bound(distance=1e-8, checks=(Check("all_three_found", "==", 1.0),
                                                   Check("error_x_delta2", "<=", 1e-15))),
                      measure_cubic_clusters),
        StabilityCase("LOD cut, perspective clip range to 1e-6..1e13", "cpu",
                      "lod_cut (LOD on and off) under huge far / near: the cut of an ordinary range",
                      Bound(checks=(Check("same_cut", "==", 1.0),)), measure_lod_clip_range),
    ]
