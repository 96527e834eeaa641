"""Tiled fitting: a scan too big for one fit is cut into the cells of an
adaptive octree of its bounding cube (cells holding more than `tile_points`
points split), each tile is fitted alone (pipeline.fit_points) on its points
plus an overlap band, and the tiles' nodes are merged into one hierarchy
with one root.

* Ownership: a node is kept from the tile whose core cell holds its centre
  (a centre in an empty cell is kept by the tile that made it).  Every tile
  saw the data around its border (the band is TILE_OVERLAP of its edge), so
  the leaves on both sides of a border fit the same points and blend without
  a crack, step or second sheet; a fit's coverage test keeps its leaves off
  the band's outer edge, where its data stops.
* Border points that no kept leaf holds (within PATCH_RHO of its radius)
  get the leaves that held them in their own tile's fit.
* Orientation: a cloud without normals gets PCA normals per tile (on the
  tile and its band), turned to agree across tiles through the band's shared
  points (largest agreements first), then fitted with them.
* Top levels: each tile's own root stands for the tile; every octree cell
  above the tiles gets a node fitted (local_fit.fit_nodes) to a sample of
  the points below it, with the octree stage's support rule.
* Colours: the tiles are fitted without them; after the merge every node
  gets its colour from the whole scan (colours.node_colours), as in one fit.

Each tile task is a top-level function on plain arrays (tile_normals_task,
tile_fit_task), so parallel.py runs them in processes and cli/cluster.py on
a Dask cluster; the merge is in tile order, so any runner gives the same nodes."""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from ..errors import SlimInputError
from ..formats.scan_io import Scan
from ..model import SlimModel
from ..model.polynomial import MONOMIAL_DEGREE
from .assembly import worst_leaf
from .colours import node_colours
from .constants import OUTLIER_LISTED, PATCH_RHO, RADIUS_FACTOR
from .options import FitOptions, Progress, ProgressFn, tolerance_for
from .sphere_index import SphereIndex
from .tile_plan import FINE_LEVEL, TILE_POINTS, TilePlan, bounds, plan_tiles, tile_members

TILE_OVERLAP = 0.15  # band around each tile, x its edge: wider than the leaves at a border (coverage keeps them in)
TILE_SAMPLE = 4096  # points per tile that the levels above the tiles are fitted to
TILE_MIN_POINTS = 3  # tiles with fewer points (band included) are not fitted: nothing to fit


# ------------------------------------------------------------------ tasks
def tile_normals_task(task: dict) -> dict:
    """Worker: PCA normals of one tile's points, oriented by propagation."""
    from .normals import estimate_normals, orient_normals

    p = task["points"]
    if len(p) < TILE_MIN_POINTS:
        return {"tile": task["tile"], "normals": np.zeros((len(p), 3))}
    centre = p.mean(axis=0)
    q = p - centre
    normals, _ = estimate_normals(q)
    normals, _ = orient_normals(q, normals)
    return {"tile": task["tile"], "normals": normals}


def _merged_outliers(fits: list[dict], dropped: bool) -> dict:
    """The tiles' outlier reports as one: counts summed (a cluster in an
    overlap band counts once per tile that saw it), the largest first."""
    reports = [f["outliers"] for f in fits if "outliers" in f]
    where = sorted((w for r in reports for w in r.get("where", [])), key=lambda w: -w["points"])
    return {"clusters": int(sum(r.get("clusters", 0) for r in reports)),
            "points": int(sum(r.get("points", 0) for r in reports)),
            "dropped": bool(dropped), "where": where[:OUTLIER_LISTED]}


def tile_fit_task(task: dict) -> dict:
    """Worker: fit one tile; the model's arrays (model units), its metadata,
    and a sample of its core points with the normals it used."""
    from .pipeline import fit_points

    p, nrm, faces = task["points"], task["normals"], task["faces"]
    out = {"tile": task["tile"], "model": None, "error": None}
    if len(p) < TILE_MIN_POINTS:
        out["error"] = f"{len(p)} points"
        return out
    t0 = time.process_time()
    try:
        model = fit_points(p, nrm, faces, FitOptions(**task["options"]), task.get("progress"))
    except SlimInputError as exc:  # e.g. a tile whose few points are collinear
        out["error"] = str(exc)
        return out
    fit = model.metadata["fit"]
    sign = -1.0 if fit.get("normals_flipped") else 1.0  # the fit turned the given normals: undo, for one sign
    out["model"] = {k: getattr(model, k) for k in ("centers", "radii", "degrees", "coeffs", "parents", "errors")}
    out["model"]["coeffs"] = model.coeffs * sign
    out["fit"] = fit
    out["cpu_seconds"] = time.process_time() - t0
    core = np.flatnonzero(task["core"])
    pick = core[np.linspace(0, len(core) - 1, min(TILE_SAMPLE, len(core))).astype(np.int64)] if len(core) else core
    out["sample"] = p[pick]
    out["sample_normals"] = None if nrm is None else nrm[pick]
    return out


class SerialRunner:
    """Runs tile tasks one after the other in this process."""
    workers = 1
    kind = "serial"

    def imap(self, fn, tasks):
        for i, task in enumerate(tasks):
            yield i, fn(task)

    def close(self):
        pass


# ------------------------------------------------------------------ driver
def fit_tiled(scan: Scan, options: FitOptions | None = None, progress: ProgressFn | None = None, *,
              tile_points: int = TILE_POINTS, overlap: float = TILE_OVERLAP, runner=None) -> SlimModel:
    """Fit a cleaned Scan tile by tile (see the module docstring).  A scan
    of at most tile_points points is one ordinary fit.  runner: where the
    tile tasks run (parallel.make_runner / cli/cluster.ClusterRunner);
    serial when None."""
    from .pipeline import fit_scan

    options = (options or FitOptions()).check()
    report = Progress(progress)
    t0 = time.perf_counter()
    pts = scan.points
    n = len(pts)
    if n <= tile_points:
        return fit_scan(scan, options, progress)
    runner = runner or SerialRunner()
    report(0.0, "planning tiles")
    plan = plan_tiles(pts, tile_points)
    if plan.count == 1:
        return fit_scan(scan, options, progress)
    offsets, members, owner = tile_members(pts, plan, overlap)
    lo, hi = plan.lo, plan.lo + plan.size
    mn, mx = bounds(pts)
    diag = float(np.linalg.norm(mx - mn))
    tol = tolerance_for(options, diag)
    tile_opts = {**asdict(options), "tolerance": tol, "relative": False}
    estimated = scan.normals is None and scan.faces is None
    normals = scan.normals
    if estimated:
        normals = _aligned_normals(pts, plan, offsets, members, owner, runner, report)
    report(0.2, f"fitting {plan.count} tiles ({runner.kind}, {runner.workers} workers)")
    results = [None] * plan.count
    done = 0
    tasks = (_fit_task(t, pts, normals, scan.faces, offsets, members, owner, tile_opts) for t in range(plan.count))
    for t, res in runner.imap(tile_fit_task, tasks):
        results[t] = res
        done += 1
        report(0.2 + 0.7 * done / plan.count, f"tile {done}/{plan.count} fitted")
    failed = [f"tile {r['tile']}: {r['error']}" for r in results if r["model"] is None]
    if len(failed) == plan.count:
        raise SlimInputError(f"{scan.source}: no tile could be fitted ({failed[0]})")
    report(0.92, "merging tiles")
    model = _merge(plan, results, pts, owner, offsets, members, overlap, options, tol, diag, 0.5 * (mn + mx))
    model.oriented = not estimated
    fits = [r["fit"] for r in results if r["model"] is not None]
    leaf = model.is_leaf
    model.metadata = {"source": scan.source, "fit": {
        "tolerance": tol, "tolerance_option": options.tolerance, "relative": options.relative,
        "max_degree": options.max_degree, "diag": diag, "input_points": int(n),
        "points_used": int(sum(f["points_used"] for f in fits)),
        "dropped": {**dict(scan.dropped), "outliers": int(sum(f["dropped"].get("outliers", 0) for f in fits))},
        "normals": "estimated" if estimated else "given",
        "leaves_over_tolerance": int(np.sum(model.errors[leaf] > tol * 1.000001)),
        "worst_leaf": worst_leaf(model, leaf),
        **({"outliers": _merged_outliers(fits, options.remove_outliers)} if any("outliers" in f for f in fits) else {}),
        "degree_histogram": {str(d): int(np.sum(model.degrees[leaf] == d)) for d in (1, 2, 3)},
        "tiles": {"count": plan.count, "fitted": len(fits), "tile_points": int(tile_points), "overlap": overlap,
                  "runner": runner.kind, "workers": runner.workers,
                  "failed": failed,
                  "largest": int(np.diff(offsets).max()),
                  "cpu_seconds": round(sum(r.get("cpu_seconds", 0.0) for r in results), 3)},
    }}
    if scan.colors is not None:  # over the whole scan: tile borders need no colour merge
        report(0.99, "averaging the scan's colours per node")
        model.colors = node_colours(model, pts, scan.colors)
    model.metadata["fit"]["seconds"] = round(time.perf_counter() - t0, 3)
    report(1.0, f"fitted {model.node_count} nodes ({int(leaf.sum())} leaves) in {plan.count} tiles")
    return model.validate()


def _fit_task(t, pts, normals, faces, offsets, members, owner, tile_opts) -> dict:
    ids = members[offsets[t]:offsets[t + 1]]
    tile_faces = None
    if faces is not None and len(ids):
        local = np.full(len(pts), -1, dtype=np.int64)
        local[ids] = np.arange(len(ids))
        f = local[faces]
        tile_faces = f[np.all(f >= 0, axis=1)]
        if len(tile_faces) == 0:
            tile_faces = None
    return {"tile": t, "points": np.asarray(pts[ids], dtype=np.float64),
            "normals": None if normals is None else np.asarray(normals[ids], dtype=np.float64),
            "faces": tile_faces, "core": owner[ids] == t, "options": tile_opts}


def _aligned_normals(pts, plan, offsets, members, owner, runner, report) -> np.ndarray:
    """PCA normals per tile, turned to agree across tiles on the points
    their bands share; each point keeps its own tile's normal."""
    report(0.02, f"estimating normals in {plan.count} tiles")
    tasks = ({"tile": t, "points": np.asarray(pts[members[offsets[t]:offsets[t + 1]]], dtype=np.float64)}
             for t in range(plan.count))
    per_tile = [None] * plan.count
    for t, res in runner.imap(tile_normals_task, tasks):
        per_tile[t] = res["normals"]
    normals = np.zeros((len(pts), 3))
    for t in range(plan.count):
        ids = members[offsets[t]:offsets[t + 1]]
        core = owner[ids] == t
        normals[ids[core]] = per_tile[t][core]
    # agree[t, u]: sum over tile t's band points owned by u of n_t . n_u
    agree = np.zeros((plan.count, plan.count))
    for t in range(plan.count):
        ids = members[offsets[t]:offsets[t + 1]]
        band = owner[ids] != t
        dots = np.einsum("ij,ij->i", per_tile[t][band], normals[ids[band]])
        np.add.at(agree[t], owner[ids[band]], dots)
    agree = agree + agree.T
    sign = np.zeros(plan.count)
    sizes = np.diff(offsets)
    # Prim's tree over the tiles, strongest agreement first (tens of tiles).
    while np.any(sign == 0):
        if not np.any(sign != 0):
            sign[int(np.argmax(np.where(sign == 0, sizes, -1)))] = 1.0
        w = np.abs(agree) * (sign != 0)[:, None] * (sign == 0)[None, :]
        t, u = np.unravel_index(int(np.argmax(w)), w.shape)
        if w[t, u] <= 0:  # a group no band reaches: start it from its largest tile
            sign[int(np.argmax(np.where(sign == 0, sizes, -1)))] = 1.0
            continue
        sign[u] = sign[t] * (1.0 if agree[t, u] > 0 else -1.0)
    normals *= sign[np.clip(owner, 0, None)][:, None]
    # The single fit's convention: the point farthest along +x faces +x.
    far = int(np.argmax(np.asarray(pts[:, 0])))
    if normals[far, 0] < 0:
        normals = -normals
    return normals


def _merge(plan, results, pts, owner, offsets, members, overlap, options, tol, diag, centre) -> SlimModel:
    cols = {k: [] for k in ("centers", "radii", "degrees", "coeffs", "parents", "errors")}
    base = 0
    tile_node = np.full(plan.count, -1, dtype=np.int64)
    pieces = []
    for t, res in enumerate(results):
        m = res["model"]
        if m is None:
            continue
        par = m["parents"]
        root = int(np.flatnonzero(par < 0)[0])
        own = plan.owner(m["centers"])
        keep = (own == t) | (own < 0)
        leaf = np.ones(len(par), dtype=bool)
        leaf[par[par >= 0]] = False
        keep[root] = True
        keep |= _uncovered_leaves(t, m, leaf, keep, pts, owner, offsets, members, plan, overlap)
        pieces.append((t, m, keep, root))
    # Lay out: upper cells, then per tile its root and kept nodes.
    upper = _upper_nodes(plan, results, options, tol, diag, centre)
    n_up = len(upper["radii"])
    for key in cols:
        cols[key].append(upper[key])
    base = n_up
    for t, m, keep, root in pieces:
        idx = np.flatnonzero(keep)
        remap = np.full(len(keep), -1, dtype=np.int64)
        remap[idx] = np.arange(len(idx)) + base
        par = m["parents"].copy()
        # Climb to the nearest kept ancestor (tree depth steps, vectorized).
        anc = par[idx].copy()
        while True:
            climb = (anc >= 0) & ~keep[np.clip(anc, 0, None)]
            if not climb.any():
                break
            anc[climb] = par[anc[climb]]
        new_par = np.where(anc >= 0, remap[np.clip(anc, 0, None)], -1)
        new_par[idx == root] = upper["tile_parent"][t]
        tile_node[t] = remap[root]
        for key in ("centers", "radii", "degrees", "coeffs", "errors"):
            cols[key].append(m[key][idx])
        cols["parents"].append(new_par)
        base += len(idx)
    return SlimModel(*(np.concatenate(cols[k]) for k in ("centers", "radii", "degrees", "coeffs", "parents")),
                     np.concatenate(cols["errors"]), True, {})


def _uncovered_leaves(t, m, leaf, keep, pts, owner, offsets, members, plan, overlap) -> np.ndarray:
    """Tile t's dropped leaves that hold (within PATCH_RHO) one of its own
    points near its border that none of its kept leaves holds.  Points well
    inside the core are held by kept leaves (their leaves' centres are in the
    core); the rest is settled by the tiles on the other side."""
    ids = members[offsets[t]:offsets[t + 1]]
    ids = ids[owner[ids] == t]
    a, b = plan.boxes(0.0)
    edge = b[t] - a[t]
    p = np.asarray(pts[ids], dtype=np.float64)
    near = np.any((p - a[t] < overlap * edge) | (b[t] - p < overlap * edge), axis=1)
    p = p[near]
    extra = np.zeros(len(leaf), dtype=bool)
    if len(p) == 0:
        return extra
    kept = np.flatnonzero(leaf & keep)
    pid, _ = SphereIndex(m["centers"][kept], m["radii"][kept] * PATCH_RHO).point_pairs(p)
    lost = np.setdiff1d(np.arange(len(p)), pid)
    if lost.size:
        cand = np.flatnonzero(leaf & ~keep)
        _, sph = SphereIndex(m["centers"][cand], m["radii"][cand] * PATCH_RHO).point_pairs(p[lost])
        extra[cand[np.unique(sph)]] = True
    return extra


def _upper_nodes(plan, results, options, tol, diag, centre) -> dict:
    """A node per octree cell above the tiles, fitted to the tiles' samples
    below it (normalized frame: centred, unit diagonal); parents before
    children, the first is the root."""
    from .local_fit import fit_nodes

    cells = plan.inner
    n = len(cells)
    index = {(lv, tuple(ijk)): i for i, (lv, ijk) in enumerate(cells)}
    parent = np.full(n, -1, dtype=np.int64)
    for i, (lv, ijk) in enumerate(cells):
        if lv > 0:
            parent[i] = index[(lv - 1, tuple(np.asarray(ijk) >> 1))]
    tile_parent = np.array([index.get((int(lv) - 1, tuple(ijk >> 1)), -1) for lv, ijk in zip(plan.levels, plan.ijk)])
    # Each cell's sample: the samples of the tiles below it.
    sp, sn, cell_of = [], [], []
    for t, res in enumerate(results):
        if res["model"] is None or len(res["sample"]) == 0:
            continue
        nrm = res["sample_normals"]
        if nrm is None:  # a mesh tile: its fit's normals are not returned; use its leaves' gradients
            nrm = _normals_from_model(res["model"], res["sample"])
        up = int(tile_parent[t])
        while up >= 0:
            sp.append(res["sample"]), sn.append(nrm), cell_of.append(np.full(len(res["sample"]), up))
            up = int(parent[up])
    p = (np.concatenate(sp) - centre) / diag
    nrm = np.concatenate(sn)
    cell_of = np.concatenate(cell_of)
    order = np.argsort(cell_of, kind="stable")
    off = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(cell_of, minlength=n), out=off[1:])
    c = np.zeros((n, 3))
    np.add.at(c, cell_of, p)
    c /= np.maximum(np.diff(off), 1)[:, None]
    far = np.zeros(n)
    np.maximum.at(far, cell_of, np.linalg.norm(p - c[cell_of], axis=1))
    r = np.maximum(RADIUS_FACTOR * far, 1e-9)
    fits = fit_nodes(p, nrm, c, r, off, order, options.max_degree, options.normal_weight, options.curvature_weight)
    err = fits.err_max[:, :options.max_degree]
    within = err <= tol / diag
    deg = np.where(within.any(axis=1), np.argmax(within, axis=1), np.argmin(err, axis=1))
    coeffs = fits.coeffs[np.arange(n), deg]
    degree = deg + 1
    coeffs = np.where(MONOMIAL_DEGREE[None, :] <= degree[:, None], coeffs, 0.0)
    errors = err[np.arange(n), deg]
    return {"centers": c * diag + centre, "radii": r * diag, "degrees": degree.astype(np.int8), "coeffs": coeffs,
            "parents": parent, "errors": np.where(np.isfinite(errors), errors * diag, 0.0),
            "tile_parent": tile_parent}


def _normals_from_model(m: dict, x: np.ndarray) -> np.ndarray:
    """Unit gradients of the nearest leaf's polynomial at the given points."""
    from ..model.polynomial import gradient

    par = m["parents"]
    leaf = np.ones(len(par), dtype=bool)
    leaf[par[par >= 0]] = False
    ids = np.flatnonzero(leaf)
    pid, sph = SphereIndex(m["centers"][ids], m["radii"][ids]).point_pairs(x)
    best = np.full(len(x), -1, dtype=np.int64)
    d = np.linalg.norm(x[pid] - m["centers"][ids[sph]], axis=1) / m["radii"][ids[sph]]
    order = np.lexsort((d, pid))
    first = np.r_[True, pid[order][1:] != pid[order][:-1]] if len(order) else np.zeros(0, bool)
    best[pid[order][first]] = ids[sph[order][first]]
    best = np.where(best < 0, ids[0], best)
    u = (x - m["centers"][best]) / m["radii"][best][:, None]
    g = gradient(m["coeffs"][best], u)
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)


__all__ = ["TILE_POINTS", "TILE_OVERLAP", "TilePlan", "plan_tiles", "fit_tiled", "SerialRunner",
           "tile_fit_task", "tile_normals_task"]
