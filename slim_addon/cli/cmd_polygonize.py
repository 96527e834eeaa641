"""`polygonize MODEL -o MESH.ply|obj`: mesh a SLIM surface (core/polygonize.py).

    polygonize MODEL -o MESH.ply|obj [--resolution R] [--relative]
               [--adaptive [--tolerance T]] [--reference SCAN] [--report REPORT.json]

--resolution is the lattice cell edge in model units, or with --relative a
fraction of the model's bounding-box diagonal (default
core/defaults.MESH_RESOLUTION, 1/128 of it, as in Blender's Convert to Mesh).
REPORT.json: vertices, faces, seconds, watertight and the other topology
checks, the distance of the vertices (and face centroids) to the zero set,
and with --reference the distance of the scan's points to the mesh.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from ..core import defaults
from .arg_types import json_path, mesh_path, positive_float

MAX_REFERENCE_POINTS = 200_000


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("polygonize", help="convert a SLIM model to a watertight triangle mesh",
                              description="Extract the zero set of a .slim/.slim2t model as a triangle mesh "
                                          "(sparse marching tetrahedra, vertices projected onto the surface).")
    p.add_argument("model", help="model file (.slim or .slim2t)")
    p.add_argument("-o", "--output", required=True, type=mesh_path, help="output mesh (.ply or .obj)")
    p.add_argument("--resolution", type=positive_float, metavar="R",
                   help="lattice cell edge in model units (with --relative: fraction of the diagonal); "
                        f"default {defaults.MESH_RESOLUTION:g} of the diagonal")
    p.add_argument("--relative", action="store_true",
                   help="read --resolution as a fraction of the bounding-box diagonal of the drawn supports")
    p.add_argument("--adaptive", action="store_true",
                   help="split edges whose midpoint is farther than --tolerance from the surface")
    p.add_argument("--tolerance", type=positive_float, metavar="T",
                   help="adaptive tolerance in model units (default: cell edge / 100)")
    p.add_argument("--reference", metavar="SCAN", help="scan (mesh or point cloud) to measure the mesh against")
    p.add_argument("--report", type=json_path, metavar="REPORT.json", help="write the measurements here")
    p.add_argument("-v", "--verbose", action="store_true", help="print progress to stderr")
    p.set_defaults(run=run)


def mesh_arguments(args) -> dict:
    """api.to_mesh's resolution, relative, adaptive and tolerance from the command line."""
    from ..core.errors import SlimInputError

    if args.relative and args.resolution is None:
        raise SlimInputError("--relative needs --resolution (a fraction of the diagonal, e.g. 0.01)")
    if args.tolerance is not None and not args.adaptive:
        raise SlimInputError("--tolerance only applies with --adaptive")
    if args.resolution is None:
        resolution, relative = defaults.MESH_RESOLUTION, True
    else:
        resolution, relative = args.resolution, args.relative
    return {"resolution": resolution, "relative": relative, "adaptive": args.adaptive, "tolerance": args.tolerance}


def run(args) -> int:
    from .. import api
    from ..core.mesh.field import SlimField
    from ..core.formats.mesh_io import write_mesh
    from ..core.mesh.orient import orient_model

    options = mesh_arguments(args)
    t0 = time.perf_counter()
    model = _load_model(args.model)
    reference = _load_points(args.reference) if args.reference else None  # fail before the work
    orientation = None
    if not model.oriented:
        model = orient_model(model.validate())
        orientation = model.metadata.get("orientation")
    field = SlimField(model.validate())
    progress = _print_progress if args.verbose else None
    mesh = api.to_mesh(field, progress=progress, **options)
    write_mesh(args.output, mesh.vertices, mesh.faces, mesh.normals,
               comment=f"polygonized from {args.model} by slim_addon")
    seconds = time.perf_counter() - t0
    topo = mesh.topology()
    print(f"wrote {args.output}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
          f"watertight {'yes' if topo['watertight'] else 'no'}, {seconds:.2f} s")
    ref = None
    if reference is not None:
        ref = reference_distance(reference, mesh)
        ref["path"] = args.reference
        print(f"reference {args.reference}: {ref['points_used']} points, distance to the mesh "
              f"rms {ref['rms']:.3g}, max {ref['max']:.3g}, {ref['points_beyond_reach']} beyond {ref['reach']:.3g}")
    if args.report:
        report = build_report(field, mesh, seconds, args)
        if orientation is not None:
            report["orientation"] = orientation
        if ref is not None:
            report["reference"] = ref
        _write_json(args.report, report)
    return 0


def build_report(field, mesh, seconds: float, args) -> dict:
    from ..core.mesh.polygonize import zero_set_distance

    centroids = mesh.vertices[mesh.faces].mean(axis=1)
    # Vertices in gaps between supports lie on the field's short extension.
    reach = float(mesh.stats.get("extension_reach", 0.0))
    return {
        "model": args.model,
        "mesh": args.output,
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "seconds": seconds,
        "polygonize_seconds": mesh.stats.get("seconds"),
        "resolution": mesh.cell_size,
        "adaptive": bool(args.adaptive),
        **mesh.topology(),
        "distance_to_zero_set": {
            "vertices": _summary(zero_set_distance(field, mesh.vertices, reach=reach)),
            "vertices_along_gradient": _summary(zero_set_distance(field, mesh.vertices, along_gradient=True,
                                                                 reach=reach)),
            "face_centroids": _summary(zero_set_distance(field, centroids, reach=reach)),
            "method": "first order |f| / |grad f| with the polygonizer's field; along_gradient: length "
                      "of the Newton path to f = 0; face centroids measure the flat triangles' deviation",
        },
        "stats": {k: v for k, v in mesh.stats.items() if k != "seconds"},
    }


def reference_distance(points: np.ndarray, mesh) -> dict:
    """Distance of a scan's points (at most MAX_REFERENCE_POINTS, a seeded
    random subset) to the mesh."""
    from ..core.fit.triangle_index import TriangleIndex

    total = len(points)
    if total > MAX_REFERENCE_POINTS:
        keep = np.random.default_rng(0).choice(total, MAX_REFERENCE_POINTS, replace=False)
        points = points[keep]
    index = TriangleIndex(mesh.vertices, mesh.faces)
    reach = 2.0 * mesh.cell_size
    dist = index.distance(points, reach)
    far = ~np.isfinite(dist)
    if far.any():  # a second, wider look for the few far points
        reach = 32.0 * mesh.cell_size
        dist[far] = index.distance(points[far], reach)
    beyond = ~np.isfinite(dist)
    out = {"points": int(total), "points_used": int(len(points)),
           "points_beyond_reach": int(beyond.sum()), "reach": reach}
    out.update(_summary(dist[~beyond]))
    return out


def _load_model(path: str):
    from .. import api

    return api.load(path)


def _load_points(path: str) -> np.ndarray:
    from ..core.errors import SlimInputError

    try:
        import trimesh

        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise SlimInputError(f"{path}: cannot read the reference scan: {exc}") from None
    if hasattr(loaded, "geometry"):  # a Scene: all of its parts
        parts = [np.asarray(g.vertices) for g in loaded.geometry.values() if hasattr(g, "vertices")]
        points = np.concatenate(parts) if parts else np.zeros((0, 3))
    else:
        points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    points = points.reshape(-1, 3) if points.size else np.zeros((0, 3))
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        raise SlimInputError(f"{path}: the reference scan has no points")
    return points


def _summary(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=np.float64)
    ok = v[np.isfinite(v)]
    if ok.size == 0:
        return {"max": None, "rms": None, "mean": None, "count": 0, "failed": int(v.size)}
    return {"max": float(ok.max()), "rms": float(np.sqrt(np.mean(ok ** 2))), "mean": float(ok.mean()),
            "count": int(ok.size), "failed": int(v.size - ok.size)}


def _write_json(path: str, data: dict) -> None:
    from ..core.formats.model_io import atomic_write_bytes

    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode("utf-8"))


def _print_progress(fraction: float, message: str) -> None:
    print(f"[{100 * fraction:5.1f}%] {message}", file=sys.stderr)
