"""LOD cut and view-frustum culling (core/lod.py, core/hierarchy.py) and the
synthetic hierarchies they are proven on (core/synthetic.py)."""

import functools
import math

import numpy as np
import pytest

from slim_addon.core import defaults
from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimInputError
from slim_addon.core.lod import cost as lod_cost
from slim_addon.core.lod.hierarchy import flatten_hierarchy, subtree_bounds
from slim_addon.core.lod.cut import DEFAULT_ERROR_PIXELS, LodCutter, LodSettings, ViewSpec, lod_cut
from slim_addon.core.model import SlimModel
from slim_addon.core.lod.shading import DIRECT_LEAVES, normal_deviation
from slim_addon.core.model.polynomial import distance_estimate, monomial_basis, monomial_gradient_basis
from slim_addon.core.render.raycast import render
from slim_verify.synthetic import rippled_torus

# A gentler relief than the million-node default, so that a 128-pixel full
# view over-resolves it the way a 512-pixel view over-resolves the default.
GENTLE_RIPPLES = ((0.04, 6, 3), (0.012, 18, 7))


@pytest.fixture(scope="module")
def torus():
    """98,298 nodes, 73,728 leaves, 7 levels."""
    return rippled_torus((6, 3), 7, ripples=GENTLE_RIPPLES)


@pytest.fixture(scope="module")
def small_torus():
    """16,380 nodes, 12,288 leaves, 6 levels."""
    return rippled_torus((4, 3), 6, ripples=GENTLE_RIPPLES)


def leaf_framing(model, size, **kw):
    leaf = model.is_leaf
    lo, hi = model.bounds(leaves_only=True)
    center = 0.5 * (lo + hi)
    radius = float((np.linalg.norm(model.centers[leaf] - center, axis=1) + model.radii[leaf]).max())
    return Camera.framing(center, radius, size, size, **kw)


@functools.lru_cache(maxsize=None)
@functools.lru_cache(maxsize=None)
def random_forest(n=3000, roots=7, seed=0):
    """Irregular branching; children are shifted and some stick far out of
    their parent's support, so subtree bounds must grow bottom-up. One
    model per arguments, shared by the tests (none changes it), so the
    references' memos (reference_deviation) serve them all."""
    rng = np.random.default_rng(seed)
    parents = np.full(n, -1, dtype=np.int64)
    parents[roots:] = [rng.integers(0, i) for i in range(roots, n)]
    centers = np.zeros((n, 3))
    radii = np.zeros(n)
    centers[:roots] = rng.normal(0, 2, (roots, 3))
    radii[:roots] = 1.5
    for i in range(roots, n):
        p = parents[i]
        reach = 3.0 if rng.random() < 0.05 else 0.8
        centers[i] = centers[p] + rng.normal(0, reach * radii[p], 3)
        radii[i] = radii[p] * rng.uniform(0.4, 0.9)
    order = rng.permutation(n)  # ids not in breadth-first order
    inv = np.empty(n, dtype=np.int64)
    inv[order] = np.arange(n)
    parents = np.where(parents >= 0, inv[np.clip(parents, 0, None)], -1)[order]
    coeffs = np.zeros((n, 20))
    coeffs[:, 3] = 1.0
    errors = radii[order] ** 3 * rng.uniform(0.05, 0.2, n)
    model = SlimModel(centers[order], radii[order], np.ones(n, np.int8), coeffs, parents, errors)
    return model.validate()


# ------------------------------------------------------------ independent checks
def ancestors(model):
    """(levels+1, N) table: row k = k-th ancestor of each node (or -1)."""
    rows = [np.arange(model.node_count)]
    while np.any(rows[-1] >= 0):
        prev = rows[-1]
        rows.append(np.where(prev >= 0, model.parents[np.clip(prev, 0, None)], -1))
    return np.array(rows[:-1])


def drawn_over_leaves(model, ids):
    """For every leaf, how many drawn nodes are it or its ancestors."""
    drawn = np.zeros(model.node_count + 1, dtype=np.int64)  # slot -1: "no ancestor"
    drawn[ids] = 1
    anc = ancestors(model)[:, model.is_leaf]
    return drawn[anc].sum(axis=0)


def frustum_distance(camera, points):
    """Exact Euclidean distance from points to the camera's frustum, by
    Dykstra's projection onto the intersection of its six half-spaces."""
    view = camera.view_matrix()
    x = points @ view[:3, :3].T + view[:3, 3]
    p = camera.projection_matrix()
    planes = np.array([p[3] + p[0], p[3] - p[0], p[3] + p[1], p[3] - p[1], p[3] + p[2], p[3] - p[2]])
    planes /= np.linalg.norm(planes[:, :3], axis=1)[:, None]
    y = x.copy()
    incr = np.zeros((6,) + x.shape)
    for _ in range(200):
        for k in range(6):
            z = y + incr[k]
            s = z @ planes[k, :3] + planes[k, 3]
            y_new = z - np.minimum(s, 0.0)[:, None] * planes[k, :3]
            incr[k] = z - y_new
            y = y_new
    return np.linalg.norm(y - x, axis=1)


def reference_cut(model, view, settings):
    """Node-by-node recursion of the documented rules (slow, obviously right)."""
    offsets, kids = model.children_csr()
    _, bound = subtree_bounds(model)
    planes = view.frustum_planes()
    sigma = view.length_scale()
    k = view.pixels_per_unit()
    mode = settings.mode
    if mode == "error" and not np.any(model.errors[~model.is_leaf] > 0):
        mode = "radius"
    near = view.near_depth()
    out = []
    stack = list(np.flatnonzero(model.parents < 0))
    while stack:
        i = stack.pop()
        d = planes[:, :3] @ model.centers[i] + planes[:, 3]
        if settings.cull and np.any(d < -sigma * bound[i]):
            continue
        children = kids[offsets[i]:offsets[i + 1]]
        size = model.errors[i] if mode == "error" else model.radii[i]
        if view.perspective:
            depth = -(view.model_view[2, :3] @ model.centers[i] + view.model_view[2, 3])
            per_unit = sigma * k / max(depth - sigma * model.radii[i], near)
            leaves_per_unit = sigma * k / max(depth + sigma * bound[i], near)  # its leaves at their farthest
        else:
            per_unit = leaves_per_unit = sigma * k
        pixels = size * per_unit
        shading_ok = settings.normal_degrees is None or reference_deviation(model, i) <= settings.normal_degrees
        cost_ok = not settings.weigh_cost or reference_cost_ok(model, (offsets, kids), i, per_unit, leaves_per_unit)
        if len(children) == 0 or (settings.enabled and pixels < settings.threshold and shading_ok and cost_ok):
            if not settings.cull or np.all(d >= -sigma * model.radii[i]):
                out.append(i)
        else:
            stack.extend(children.tolist())
    return np.sort(np.array(out, dtype=np.int64))


def reference_cost_ok(model, csr, i, per_unit, leaves_per_unit):
    """cost.py's rule for node i, leaf by leaf: its own billboard at its
    nearest depth costs no more than those of all the leaves below it at
    the subtree bound's farthest depth."""
    def one(j, per_unit):
        degree = abs(int(model.degrees[j]))
        side = 2.0 * model.radii[j] * per_unit + lod_cost.PAD_PIXELS
        return lod_cost.NODE_COST[degree] + lod_cost.FRAGMENT_COST[degree] * side ** 2

    offsets, kids = csr  # model.children_csr()
    total, todo = 0.0, [i]
    while todo:
        j = todo.pop()
        below = kids[offsets[j]:offsets[j + 1]]
        todo.extend(below) if len(below) else None
        total += one(j, leaves_per_unit) if not len(below) else 0.0
    return one(i, per_unit) <= total


def evaluate(k, u):
    return float(monomial_basis(u) @ k)


def gradient(k, u):
    return monomial_gradient_basis(u) @ k


def _anchor(model, i):
    """Node i's centre taken onto its zero set by two Newton steps, its unit
    normal there and whether it is usable (shading.py's rules, one node)."""
    u = np.zeros(3)
    for _ in range(2):
        g, grad = evaluate(model.coeffs[i], u), gradient(model.coeffs[i], u)
        n2 = grad @ grad
        u = u - (g / n2) * grad if n2 > 1e-24 else u
    g, grad = evaluate(model.coeffs[i], u), gradient(model.coeffs[i], u)
    gn = np.linalg.norm(grad)
    usable = gn > 1e-12 and np.linalg.norm(u) <= 0.75 and abs(g) <= 1e-3 * gn
    return model.centers[i] + model.radii[i] * u, grad / max(gn, 1e-300), usable


def _memo_anchor(memo, model, j):
    if ("anchor", j) not in memo:
        memo["anchor", j] = _anchor(model, j)
    return memo["anchor", j]


def _turn(model, i, point, normal):
    """Degrees between node i's normal at `point` and `normal` (180 outside its support)."""
    u = (point - model.centers[i]) / model.radii[i]
    grad = gradient(model.coeffs[i], u)
    gn = np.linalg.norm(grad)
    if u @ u >= 1.0 or gn <= 1e-12:
        return 180.0
    cos = grad @ normal / gn
    return float(np.degrees(np.arccos(np.clip(cos if model.oriented else abs(cos), -1.0, 1.0))))


_REFERENCE: dict = {}  # id(model) -> (model, children CSR, {node: degrees}); holding the model keeps its id unique


def reference_deviation(model, i):
    """shading.py's figure for node i by plain recursion (slow, obviously right)."""
    if id(model) not in _REFERENCE:
        _REFERENCE[id(model)] = (model, model.children_csr(), {})
    _, (offsets, kids), memo = _REFERENCE[id(model)]
    anchor = functools.partial(_memo_anchor, memo, model)
    i = int(i)
    if i in memo:
        return memo[i]
    children = kids[offsets[i]:offsets[i + 1]]
    if len(children) == 0:
        value = 0.0
    else:
        leaves, todo = [], list(children)
        while todo:
            j = todo.pop()
            below = kids[offsets[j]:offsets[j + 1]]
            todo.extend(below) if len(below) else leaves.append(j)
        turns = []
        for j in (leaves if len(leaves) <= DIRECT_LEAVES else children):
            point, normal, usable = anchor(j)
            if not usable:
                turns.append(180.0)
            elif len(leaves) <= DIRECT_LEAVES:
                turns.append(_turn(model, i, point, normal))
            else:
                turns.append(_turn(model, i, point, normal) + reference_deviation(model, j))
        value = min(max(turns), 180.0)
    memo[i] = value
    return value


def tilted_forest(oriented: bool = True):
    """random_forest's hierarchy with curved, tilted, offset primitives (and
    for oriented=False random signs): normals that really turn."""
    base = random_forest()
    rng = np.random.default_rng(5)
    n = base.node_count
    coeffs = np.zeros((n, 20))
    grad = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.04, (n, 3))
    coeffs[:, 1:4] = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    coeffs[:, 0] = rng.normal(0, 0.02, n)
    coeffs[:, 4:10] = rng.normal(0, 0.05, (n, 6))
    coeffs[:, 10:20] = rng.normal(0, 0.01, (n, 10)) * (rng.random((n, 1)) < 0.3)
    if not oriented:
        coeffs *= np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
    degrees = np.where(np.any(coeffs[:, 10:] != 0, axis=1), 3, 2).astype(np.int8)
    return SlimModel(base.centers, base.radii, degrees, coeffs, base.parents, base.errors,
                     oriented=oriented).validate()


# ---------------------------------------------------------------- the hierarchy
def test_flattened_layout_keeps_children_contiguous_and_bounds_hold_every_descendant():
    model = random_forest()
    flat = flatten_hierarchy(model)
    n = model.node_count
    assert np.array_equal(np.sort(flat.order), np.arange(n))
    bfs_of = np.empty(n, dtype=np.int64)
    bfs_of[flat.order] = np.arange(n)
    levels = model.levels[flat.order]
    assert np.all(np.diff(levels) >= 0)  # levels are contiguous ranges
    for k in range(flat.depth):
        assert np.all(levels[flat.level_start[k]:flat.level_start[k + 1]] == k)
    # Children of node i are exactly the bfs range [first_child, first_child + count).
    parent_bfs = np.where(model.parents[flat.order] >= 0, bfs_of[np.clip(model.parents[flat.order], 0, None)], -1)
    has = parent_bfs >= 0
    pos = np.arange(n)[has]
    par = parent_bfs[has]
    assert np.all((pos >= flat.first_child[par]) & (pos < flat.first_child[par] + flat.child_count[par]))
    assert flat.child_count.sum() == has.sum()

    # Every descendant's support lies inside every ancestor's subtree bound,
    # and some children stick out of their parent's own support.
    centers, bound = subtree_bounds(model)
    anc = ancestors(model)
    sticks_out = 0
    for k in range(1, len(anc)):
        a = anc[k]
        ok = a >= 0
        reach = np.linalg.norm(model.centers[ok] - centers[a[ok]], axis=1) + model.radii[ok]
        assert np.all(reach <= bound[a[ok]] * (1 + 1e-12))
        sticks_out += int(np.count_nonzero(reach > model.radii[a[ok]]))
    assert sticks_out > 0

    # Each subtree's leaves are one contiguous range of leaf_order.
    leaf_bfs = flat.leaf_order
    assert np.all(flat.child_count[leaf_bfs] == 0) and len(leaf_bfs) == model.is_leaf.sum()
    anc_bfs = anc.copy()
    anc_bfs[anc_bfs >= 0] = bfs_of[anc_bfs[anc_bfs >= 0]]
    leaf_pos = np.empty(n, dtype=np.int64)
    leaf_pos[leaf_bfs] = np.arange(len(leaf_bfs))
    for k in range(len(anc)):
        a = anc_bfs[k][model.is_leaf]
        lp = leaf_pos[bfs_of[np.flatnonzero(model.is_leaf)]]
        ok = a >= 0
        assert np.all((lp[ok] >= flat.leaf_lo[a[ok]]) & (lp[ok] < flat.leaf_hi[a[ok]]))


@pytest.mark.parametrize("oriented", [True, False])
def test_normal_deviation_equals_the_node_by_node_reference(oriented):
    model = tilted_forest(oriented)
    flat = flatten_hierarchy(model)
    got = np.empty(model.node_count)
    got[flat.order] = normal_deviation(flat, model)
    expect = np.array([reference_deviation(model, i) for i in range(model.node_count)])
    assert np.allclose(got, expect, rtol=0, atol=1e-6)
    inner = ~model.is_leaf
    leaves_below = np.empty(model.node_count, dtype=np.int64)
    leaves_below[flat.order] = flat.leaf_hi - flat.leaf_lo
    # Every branch of the figure ran: leaves 0, measured angles, nodes that
    # cannot stand in (180), and subtrees above DIRECT_LEAVES.
    assert np.all(got[~inner] == 0)
    assert np.count_nonzero(inner & (got > 0.1) & (got < 90)) > 50
    assert np.count_nonzero(got == 180.0) > 0
    assert np.count_nonzero(inner & (leaves_below > DIRECT_LEAVES)) > 0


def test_shading_bound_keeps_lod_pixels_close_to_all_leaves(small_torus):
    """The rippled torus seen at half size: without the bound most nodes
    stand in and many pixels' normals turn; at the default bound at most 1%
    turn by more than 2 degrees."""
    model = small_torus
    lo, hi = model.bounds(leaves_only=True)
    cam = Camera.framing(0.5 * (lo + hi), float(np.linalg.norm(hi - lo)), 128, 128, direction=(0.35, 0.25, 1.0))
    full = render(model, cam)
    flat = LodCutter(model).flat
    deviation = np.empty(model.node_count)
    deviation[flat.order] = normal_deviation(flat, model)
    off, drawn = {}, {}
    for bound in (defaults.LOD_NORMAL_DEGREES, None):
        cut = LodCutter(model).cut(cam, LodSettings(normal_degrees=bound))
        lod = render(model, cam, node_ids=cut.node_ids)
        both = full["mask"] & lod["mask"]
        assert both.sum() > 800
        cos = np.sum(full["normal"][both].astype(float) * lod["normal"][both], axis=1)
        off[bound] = float(np.mean(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) > 2.0))
        drawn[bound] = cut.drawn
        inner = cut.node_ids[~model.is_leaf[cut.node_ids]]
        assert inner.size > 0  # it still coarsens where the normals allow
        if bound is not None:
            assert np.all(deviation[inner] <= bound)
    assert off[defaults.LOD_NORMAL_DEGREES] <= 0.01
    assert off[None] > 0.05 and drawn[None] < drawn[defaults.LOD_NORMAL_DEGREES]


# ------------------------------------------------------------------- the cut
@pytest.mark.parametrize("settings", [
    LodSettings(), LodSettings(pixels=0.02), LodSettings(mode="radius", pixels=4.0),
    LodSettings(enabled=False), LodSettings(cull=False), LodSettings(enabled=False, cull=False),
    LodSettings(weigh_cost=False), LodSettings(pixels=0.5, normal_degrees=None),
])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_vectorized_cut_equals_the_node_by_node_reference(settings, projection):
    model = random_forest()
    cams = [Camera.framing(*model.bounding_sphere(), 256, 192, projection=projection),
            Camera(projection, eye=(3.0, 1.0, 4.0), target=(0.5, 0.0, -1.0), fov_y_deg=30,
                   ortho_height=3.0, near=0.5, far=9.0, width=300, height=200)]
    for cam in cams:
        view = ViewSpec.from_camera(cam)
        got = np.sort(lod_cut(model, view, settings).node_ids)
        assert len(np.unique(got)) == len(got)
        assert np.array_equal(got, reference_cut(model, view, settings))


@pytest.mark.parametrize("case, settings", [
    ("full", LodSettings(pixels=1.0)), ("closeup", LodSettings()),
    ("ortho", LodSettings(mode="radius", pixels=8.0)), ("oblique", LodSettings(pixels=1.0)),
])
def test_cut_is_an_antichain_covering_every_visible_leaf_once(small_torus, case, settings):
    model = small_torus
    cams = {
        "full": leaf_framing(model, 512),
        "closeup": Camera(eye=(1.55, 0.1, 0.25), target=(1.2, 0.0, 0.0), fov_y_deg=30, near=0.02, far=5.0),
        "ortho": leaf_framing(model, 256, projection="orthographic"),
        "oblique": Camera(eye=(-0.4, -2.0, 1.2), target=(0.6, 0.4, 0.0), fov_y_deg=25, near=0.1, far=10.0,
                          width=320, height=200),
    }
    cam = cams[case]
    res = LodCutter(model).cut(cam, settings)
    count = drawn_over_leaves(model, res.node_ids)
    assert count.max() <= 1  # no node drawn together with one of its ancestors
    leaves = model.leaf_indices()
    visible = frustum_distance(cam, model.centers[leaves]) < model.radii[leaves]
    assert visible.any()
    assert np.all(count[visible] == 1)
    if case != "closeup":
        assert len(np.unique(model.levels[res.node_ids])) >= 2  # a real mix of levels


def _cubic_parents_forest():
    """random_forest with every inner node cubic and its support 2.5 times
    as wide: stand-ins that are larger and dearer per pixel than their
    leaves, as on fitted scans."""
    m = random_forest()
    degrees = np.where(m.is_leaf, 2, 3).astype(np.int8)
    radii = np.where(m.is_leaf, m.radii, 2.5 * m.radii)
    return SlimModel(m.centers, radii, degrees, m.coeffs, m.parents, m.errors).validate()


def test_cost_bound_never_draws_more_than_the_leaves():
    """With the cost bound, the cut's billboards (cost.py's model, each node
    at its own depth) never cost more than all leaves', from near or far;
    without it a coarse cut of big cubic nodes does."""
    model = _cubic_parents_forest()
    center, radius = model.bounding_sphere()
    leaves = model.leaf_indices()
    cutter = LodCutter(model)
    worst = {True: 0.0, False: 0.0}
    for zoom in (1.0, 3.0, 10.0, 40.0):
        for direction in ((0.3, 0.2, 1.0), (1.0, -0.4, 0.1), (-0.5, 1.0, -0.6)):
            for projection in ("perspective", "orthographic"):
                cam = Camera.framing(center, zoom * radius, 320, 240, direction=direction, projection=projection)
                view = ViewSpec.from_camera(cam)

                def total(ids):
                    return lod_cost.drawn_cost(model, ids, view)
                for weigh in (True, False):
                    for pixels in (1.0, 30.0):
                        cut = cutter.cut(view, LodSettings(pixels=pixels, normal_degrees=None, cull=False,
                                                           weigh_cost=weigh))
                        worst[weigh] = max(worst[weigh], total(cut.node_ids) / total(leaves))
    assert worst[True] <= 1.0 + 1e-12
    assert worst[False] > 1.5  # the model where the bound matters


def test_cost_sums_equal_the_leaves_below_each_node():
    model = _cubic_parents_forest()
    flat = flatten_hierarchy(model)
    fixed, per_fragment = lod_cost.node_terms(model.degrees[flat.order])
    sums = lod_cost.leaf_sums(flat, np.vstack([fixed, per_fragment]))
    for i in range(0, flat.node_count, 97):
        below = flat.leaf_order[flat.leaf_lo[i]:flat.leaf_hi[i]]
        side, f = 2.0 * flat.radii[below], per_fragment[below]
        np.testing.assert_allclose(sums[:, i], [fixed[below].sum(), f.sum(), (f * side).sum(),
                                                (f * side ** 2).sum()], rtol=1e-9)
    terms = lod_cost.node_terms(np.array([1, -2, 3, -3]))
    assert list(terms[1]) == [lod_cost.FRAGMENT_COST[d] for d in (1, 2, 3, 3)]


def test_object_entirely_outside_the_view_draws_zero_nodes(small_torus):
    cutter = LodCutter(small_torus)
    looking_away = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 9.0), near=0.1, far=50.0)
    too_far_left = Camera(eye=(9.0, 0.0, 4.0), target=(9.0, 0.0, 0.0), fov_y_deg=20, near=0.1, far=50.0)
    beyond_far_plane = Camera(eye=(0.0, 0.0, 20.0), target=(0.0, 0.0, 0.0), near=0.1, far=5.0)
    for cam in (looking_away, too_far_left, beyond_far_plane):
        for settings in (LodSettings(), LodSettings(enabled=False)):
            res = cutter.cut(cam, settings)
            assert res.drawn == 0
            assert res.visited <= small_torus.node_count // 10  # whole subtrees dropped near the top


def test_closeup_draws_only_nodes_in_view(small_torus):
    model = small_torus
    cam = Camera(eye=(1.55, 0.1, 0.25), target=(1.2, 0.0, 0.0), fov_y_deg=30, near=0.02, far=5.0)
    res = LodCutter(model).cut(cam)
    ids = res.node_ids
    dist = frustum_distance(cam, model.centers[ids])
    # Six-plane sphere tests are conservative near frustum edges and corners
    # (a sphere outside a corner can be within r of all three planes): at
    # most sqrt(3) r away.  Nothing drawn lies farther.
    assert np.all(dist <= math.sqrt(3) * model.radii[ids] + 1e-9)
    assert np.mean(dist <= model.radii[ids]) > 0.97
    # Nodes far outside (most of the model) are never drawn, at any level.
    everything = frustum_distance(cam, model.centers)
    far_out = everything > math.sqrt(3) * model.radii + 1e-9
    assert far_out.mean() > 0.5
    assert not np.any(far_out[ids])
    # ... and no node stopped coarsely: the close-up refines below the roots.
    assert model.levels[ids].min() >= 2
    assert res.culled > 0


def test_lod_off_gives_exactly_the_visible_leaves(small_torus):
    model = small_torus
    cam = Camera(eye=(1.9, 0.3, 0.4), target=(1.0, 0.0, 0.0), fov_y_deg=35, near=0.05, far=6.0)
    cutter = LodCutter(model)
    ids = np.sort(cutter.cut(cam, LodSettings(enabled=False)).node_ids)
    view = ViewSpec.from_camera(cam)
    planes = view.frustum_planes()
    leaves = model.leaf_indices()
    d = model.centers[leaves] @ planes[:, :3].T + planes[:, 3]
    assert np.array_equal(ids, leaves[np.all(d >= -model.radii[leaves][:, None], axis=1)])
    assert 0 < len(ids) < len(leaves)
    everything = cutter.cut(cam, LodSettings(enabled=False, cull=False)).node_ids
    assert np.array_equal(np.sort(everything), leaves)


def test_cut_coarsens_with_distance_and_threshold(small_torus):
    cutter = LodCutter(small_torus)
    near_cam = leaf_framing(small_torus, 512)
    far_cam = Camera(eye=tuple(np.array(near_cam.eye) * 8), target=near_cam.target, fov_y_deg=near_cam.fov_y_deg,
                     near=1.0, far=100.0)
    a = cutter.cut(near_cam).drawn
    b = cutter.cut(far_cam).drawn
    c = cutter.cut(near_cam, LodSettings(pixels=8 * DEFAULT_ERROR_PIXELS)).drawn
    assert b < a and c < a
    r1 = cutter.cut(near_cam, LodSettings(mode="radius", pixels=4.0)).drawn
    r2 = cutter.cut(near_cam, LodSettings(mode="radius", pixels=16.0)).drawn
    assert r2 < r1


def test_model_matrix_scale_is_the_same_as_a_scaled_model(small_torus):
    cam = Camera(eye=(3.0, 1.0, 5.0), target=(0.5, 0.2, 0.0), fov_y_deg=30, near=0.1, far=30.0)
    scaled = small_torus.transformed(2.0, np.array([0.5, 0.2, 0.0]))
    matrix = np.diag([2.0, 2.0, 2.0, 1.0])
    matrix[:3, 3] = [0.5, 0.2, 0.0]
    a = LodCutter(scaled).cut(ViewSpec.from_camera(cam))
    b = LodCutter(small_torus).cut(ViewSpec.from_camera(cam, matrix))
    assert np.array_equal(np.sort(a.node_ids), np.sort(b.node_ids))
    # Non-uniform scale: conservative bound with the largest stretch.
    stretch = np.diag([1.0, 3.0, 1.0, 1.0])
    c = LodCutter(small_torus).cut(ViewSpec.from_camera(cam, stretch))
    assert drawn_over_leaves(small_torus, c.node_ids).max() <= 1


def test_cache_freeze_and_model_version(small_torus):
    cutter = LodCutter(small_torus)
    cam = leaf_framing(small_torus, 256)
    first = cutter.cut(cam)
    again = cutter.cut(cam)
    assert again.cached and not first.cached and again.node_ids is first.node_ids
    assert not first.node_ids.flags.writeable
    moved = Camera(eye=(1.6, 0.1, 0.3), target=(1.2, 0.0, 0.0), near=0.02, far=5.0, width=256, height=256)
    other = cutter.cut(moved)
    assert not other.cached and not np.array_equal(np.sort(other.node_ids), np.sort(first.node_ids))
    cutter.frozen = True
    held = cutter.cut(cam)
    assert held.frozen and np.array_equal(held.node_ids, other.node_ids)
    cutter.frozen = False
    assert cutter.cut(moved).cached
    edited = small_torus.copy()
    edited.errors[:] = edited.errors * 0.01  # looks 100x more exact: coarser cut
    cutter.update(edited, version=1)
    fresh = cutter.cut(moved)
    assert not fresh.cached and fresh.drawn < other.drawn


def test_models_without_errors_fall_back_to_radius_mode(small_torus):
    model = small_torus.copy()
    model.errors[:] = 0.0
    cam = leaf_framing(model, 256)
    res = lod_cut(model, cam)
    assert res.mode == "radius"
    expect = lod_cut(model, cam, LodSettings(mode="radius", pixels=DEFAULT_ERROR_PIXELS))
    assert np.array_equal(np.sort(res.node_ids), np.sort(expect.node_ids))
    assert lod_cut(small_torus, cam).mode == "error"


def test_flat_model_and_empty_model():
    model = random_forest()
    roots_only = model.subset(model.parents < 0)
    res = lod_cut(roots_only, Camera.framing(*model.bounding_sphere()))
    assert res.drawn == roots_only.node_count
    empty = model.subset(np.zeros(model.node_count, dtype=bool))
    assert lod_cut(empty, Camera()).drawn == 0


def test_bad_settings_and_views_are_clear_errors():
    with pytest.raises(SlimInputError, match="mode"):
        LodSettings(mode="area")
    with pytest.raises(SlimInputError, match="threshold"):
        LodSettings(pixels=-1)
    with pytest.raises(SlimInputError, match="threshold"):
        LodSettings(pixels=float("nan"))
    with pytest.raises(SlimInputError, match="4x4"):
        ViewSpec(np.eye(3), np.eye(4), 10, 10, True)
    with pytest.raises(SlimInputError, match="finite"):
        ViewSpec(np.full((4, 4), np.nan), np.eye(4), 10, 10, True)
    with pytest.raises(SlimInputError, match="viewport"):
        ViewSpec(np.eye(4), np.eye(4), 0, 10, True)


# ------------------------------------------------------- the picture it makes
def test_lod_render_matches_all_leaves_render(torus):
    """CPU reference frames: LOD cut at the default threshold vs all leaves."""
    model = torus
    cam = leaf_framing(model, 128)
    res = LodCutter(model).cut(cam)
    leaves = model.leaf_indices()
    assert res.drawn * 3 < len(leaves)  # the cut really is coarser
    assert model.levels[res.node_ids].min() < model.levels[leaves].min()
    full = render(model, cam)
    lod = render(model, cam, node_ids=res.node_ids)
    union = full["mask"] | lod["mask"]
    both = full["mask"] & lod["mask"]
    assert both.sum() > 2000
    assert both.sum() / union.sum() >= 0.99
    cos = np.sum(full["normal"][both].astype(float) * lod["normal"][both], axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert np.mean(angle <= 2.0) >= 0.99
    # Depth: within the error the cut declares (its drawn nodes' errors plus
    # the leaves'), on >= 99% of pixels (silhouettes seen edge-on differ more).
    tolerance = model.errors[res.node_ids].max() + model.errors[leaves].max()
    dd = np.abs(full["depth"][both].astype(float) - lod["depth"][both])
    assert np.mean(dd <= tolerance) >= 0.99


# ------------------------------------------------------------- the generator
def test_synthetic_hierarchy_is_valid_and_its_errors_are_real():
    model = rippled_torus((4, 3), 6)
    model.validate()
    assert model.node_count == 12 * (4 ** 6 - 1) // 3
    assert model.is_leaf.sum() == 12 * 4 ** 5
    assert np.all(model.degrees == 2) and model.oriented
    levels = model.levels
    med = [np.median(model.errors[levels == k]) for k in range(6)]
    assert all(b < a for a, b in zip(med, med[1:]))
    assert med[-1] < med[-2] / 4  # ~r^3 once nodes are small
    # Each node's surface passes through its centre, with unit gradient.
    assert np.allclose(model.coeffs[:, 0], 0) and np.allclose(np.linalg.norm(model.coeffs[:, 1:4], axis=1), 1)
    # The stored error bounds the distance (polynomial.distance_estimate) of
    # true surface points in the support: check with other sample points.
    rng = np.random.default_rng(3)
    nodes = rng.choice(np.flatnonzero(model.levels >= 2), 200, replace=False)
    from slim_verify.synthetic import _Torus, DEFAULT_RIPPLES
    surface = _Torus(1.0, 0.4, DEFAULT_RIPPLES)
    th = np.arctan2(model.centers[nodes, 1], model.centers[nodes, 0])
    ring = np.hypot(model.centers[nodes, 0], model.centers[nodes, 1]) - 1.0
    ph = np.arctan2(model.centers[nodes, 2], ring)
    assert np.allclose(surface.point(th, ph), model.centers[nodes], atol=1e-9)
    d_th = 2 * np.pi / (4 << levels[nodes])
    d_ph = 2 * np.pi / (3 << levels[nodes])
    jitter = rng.uniform(-0.45, 0.45, (200, 16, 2))
    pts = surface.point(th[:, None] + jitter[..., 0] * d_th[:, None], ph[:, None] + jitter[..., 1] * d_ph[:, None])
    u = (pts - model.centers[nodes, None]) / model.radii[nodes, None, None]
    inside = np.sum(u * u, axis=-1) < 1
    dist = distance_estimate(model.coeffs[nodes, None], u, model.radii[nodes, None])
    assert inside.mean() > 0.9
    assert np.all(dist[inside] <= 1.05 * model.errors[nodes, None].repeat(16, 1)[inside] + 1e-12)
    assert np.median(dist[inside]) > 0  # the paraboloid is not the surface


def test_synthetic_rejects_bad_parameters():
    with pytest.raises(SlimInputError):
        rippled_torus((2, 5), 3)
    with pytest.raises(SlimInputError):
        rippled_torus((4, 3), 0)
    with pytest.raises(SlimInputError):
        rippled_torus((4, 3), 3, minor_radius=0.05)


# ------------------------------------------------------------------ the CLI
def test_cli_render_lod_flags_and_stats(tmp_path, capsys):
    import json

    from slim_addon.cli.main import main
    from slim_addon.core.formats.model_io import save_model

    model = rippled_torus((4, 3), 6, ripples=GENTLE_RIPPLES)
    path = tmp_path / "t.slim"
    save_model(model, path)
    camera = leaf_framing(model, 64)
    cam_file = tmp_path / "cam.json"
    cam_file.write_text(json.dumps(camera.to_json()))
    stats = {}
    for name, flags in (("lod", ["--lod"]), ("unbounded", ["--lod", "--lod-normal-degrees", "180"]),
                        ("no_cost", ["--lod", "--no-lod-cost"]), ("full", ["--no-lod"])):
        out = tmp_path / f"{name}.json"
        rc = main(["render", str(path), "-o", str(tmp_path / "x.png"), "--size", "64", "64",
                   "--camera", str(cam_file), *flags, "--lod-pixels", "0.2", "--stats", str(out)])
        assert rc == 0
        stats[name] = json.loads(out.read_text())
    lod, unbounded, full = stats["lod"], stats["unbounded"], stats["full"]
    assert "cut_ms" in lod and lod["cut_ms"] >= 0 and "cut_ms" not in full
    assert lod["lod"]["pixels"] == 0.2 and lod["lod"]["lod_mode"] == "error"
    assert lod["lod"]["normal_degrees"] == defaults.LOD_NORMAL_DEGREES and unbounded["lod"]["normal_degrees"] is None
    assert lod["drawn_nodes"] <= lod["lod"]["cut_nodes"]
    # The shading bound keeps some nodes the position test alone would replace.
    assert unbounded["drawn_nodes"] * 2 < lod["drawn_nodes"] < full["drawn_nodes"] <= model.is_leaf.sum()
    assert lod["lod"]["cut_nodes"] == lod_cut(model, camera, LodSettings(pixels=0.2)).drawn
    assert unbounded["lod"]["cut_nodes"] == lod_cut(model, camera, LodSettings(pixels=0.2, normal_degrees=None)).drawn
    assert lod["lod"]["weigh_cost"] is True and stats["no_cost"]["lod"]["weigh_cost"] is False
    assert stats["no_cost"]["lod"]["cut_nodes"] == lod_cut(model, camera, LodSettings(pixels=0.2,
                                                                                       weigh_cost=False)).drawn
    with pytest.raises(SystemExit) as exc:
        main(["render", str(path), "-o", str(tmp_path / "x.png"), "--lod-pixels", "0"])
    assert exc.value.code == 2
    assert "LOD threshold" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["render", str(path), "-o", str(tmp_path / "x.png"), "--lod-normal-degrees", "-1"])
    assert exc.value.code == 2
    assert "normal bound" in capsys.readouterr().err


def test_error_cut_is_the_coarsest_antichain_within_the_bounds(small_torus):
    from slim_addon.core.lod.cut import error_cut

    model = small_torus
    inner = ~model.is_leaf
    limit = float(np.median(model.errors[inner]))
    radius = float(np.median(model.radii[inner]))
    cut = error_cut(model, limit, max_radius=radius)
    flat = flatten_hierarchy(model)
    deviation = np.empty(model.node_count)
    deviation[flat.order] = normal_deviation(flat, model)
    ok = (model.errors <= limit) & (model.radii <= radius) & (deviation <= defaults.LOD_NORMAL_DEGREES)
    assert np.all(model.is_leaf[cut] | ok[cut])
    # An antichain holding every leaf once: each leaf has exactly one ancestor-or-self in the cut.
    table = ancestors(model)
    in_cut = np.zeros(model.node_count, dtype=bool)
    in_cut[cut] = True
    leaves = model.leaf_indices()
    hits = np.array([[a >= 0 and in_cut[a] for a in table[:, leaf]] for leaf in leaves]).sum(axis=1)
    assert np.all(hits == 1)
    # Coarsest: no drawn node's parent would have passed (or it would stand in).
    parents = model.parents[cut]
    assert not np.any(ok[parents[parents >= 0]])
    assert 0 < len(cut) < len(leaves)
    assert np.array_equal(error_cut(model, -1.0), np.sort(leaves))  # nothing stands in
