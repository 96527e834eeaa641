"""Sparse polygonizer against dense marching cubes on the same function.

    .venv/bin/python bench/polygonize.py [--quick] [--models sphere torus] [--divisions 48 96 192]

For each model and resolution h = diagonal / divisions it prints, for
core/polygonize.py (sparse marching tetrahedra + projection) and for
scikit-image's marching cubes on a dense grid of the same f at the same h
(a bench-only dependency: `pip install scikit-image` into .venv):
CPU seconds (process time: the machine may be shared), faces, lattice points evaluated, watertightness, the distance of
the vertices to the zero set (max |f| / |grad f|), the same at the face
centroids (how far the flat triangles stray) and the distance of the
vertices to the true analytic surface; then the ratios dense / sparse.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from slim_verify import shapes
from slim_addon.core.mesh.field import SlimField
from slim_addon.core.mesh.polygonize import mesh_topology, polygonize, zero_set_distance


def models():
    return {
        "sphere": (lambda: shapes.sphere(radius=1.0, n_nodes=320), shapes.Sphere(radius=1.0)),
        "torus": (lambda: shapes.torus(major=1.0, minor=0.4, n_nodes=2400, levels=1),
                  shapes.Torus(major=1.0, minor=0.4)),
    }


def dense_marching_cubes(field: SlimField, h: float):
    from skimage.measure import marching_cubes

    t0 = time.process_time()
    lo, hi = field.bounds()
    n = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[a] + h * np.arange(n[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = field.value(grid).reshape(tuple(n))
    covered = np.isfinite(values)
    volume = np.where(covered, values, np.nanmax(values))
    verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(h, h, h), allow_degenerate=False)
    # f is undefined outside the supports: drop the faces with a vertex on a
    # grid edge that has an uncovered end (they would wall off the supports).
    idx = verts / h
    low = np.floor(idx + 1e-3).astype(int)  # skimage returns float32 coordinates
    high = np.minimum(np.ceil(idx - 1e-3).astype(int), np.array(n) - 1)
    good_vertex = covered[tuple(low.T)] & covered[tuple(high.T)]
    faces = faces[good_vertex[faces].all(axis=1)]
    used = np.zeros(len(verts), dtype=bool)
    used[faces.ravel()] = True
    faces = (np.cumsum(used) - 1)[faces]
    return verts[used] + lo, faces.astype(np.int64), time.process_time() - t0, int(grid.shape[0])


def measure(field, truth, vertices, faces):
    centroids = vertices[faces].mean(axis=1)
    topo = mesh_topology(faces, len(vertices))
    return {
        "faces": len(faces),
        "watertight": topo["watertight"],
        "zero_v": float(np.nanmax(zero_set_distance(field, vertices))),
        "zero_c": float(np.nanmax(zero_set_distance(field, centroids))),
        "true_v": float(truth.distance(vertices).max()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", choices=sorted(models()), default=sorted(models()))
    parser.add_argument("--divisions", nargs="+", type=int, default=[48, 96, 192])
    parser.add_argument("--quick", action="store_true", help="divisions 32 64 only")
    args = parser.parse_args()
    divisions = [32, 64] if args.quick else args.divisions
    try:
        import skimage  # noqa: F401
    except ImportError:
        print("scikit-image is missing: .venv/bin/pip install scikit-image (bench only)", file=sys.stderr)
        return 1

    header = (f"{'model':7} {'div':>4} {'h':>8} {'method':12} {'cpu_s':>8} {'faces':>8} {'points':>9} "
              f"{'closed':>6} {'zero_vert':>10} {'zero_cent':>10} {'true_vert':>10}")
    for name in args.models:
        build, truth = models()[name]
        model = build()
        field = SlimField(model)
        lo, hi = field.bounds()
        diag = float(np.linalg.norm(hi - lo))
        print(f"\n{name}: {model.node_count} nodes ({len(field.nodes)} drawn), support-box diagonal {diag:.3f}")
        print(header)
        for div in divisions:
            h = diag / div
            rows = []
            t0 = time.process_time()
            mesh = polygonize(field, h)
            sparse_s = time.process_time() - t0
            rows.append(("sparse", sparse_s, mesh.stats["lattice_points"],
                         measure(field, truth, mesh.vertices, mesh.faces)))
            t0 = time.process_time()
            adaptive = polygonize(field, h, adaptive=True)
            rows.append(("sparse+adapt", time.process_time() - t0, adaptive.stats["lattice_points"],
                         measure(field, truth, adaptive.vertices, adaptive.faces)))
            v, f, dense_s, points = dense_marching_cubes(field, h)
            rows.append(("dense MC", dense_s, points, measure(field, truth, v, f)))
            for method, seconds, pts, m in rows:
                print(f"{name:7} {div:>4} {h:8.4f} {method:12} {seconds:8.2f} {m['faces']:>8} {pts:>9} "
                      f"{'yes' if m['watertight'] else 'no':>6} {m['zero_v']:10.2e} {m['zero_c']:10.2e} "
                      f"{m['true_v']:10.2e}")
            s, d = rows[0], rows[2]
            print(f"{'':7} {'':>4} {'':>8} {'dense/sparse':12} {d[1] / s[1]:8.2f} {d[3]['faces'] / s[3]['faces']:8.2f} "
                  f"{d[2] / s[2]:9.1f} {'':>6} {d[3]['zero_v'] / max(s[3]['zero_v'], 1e-300):10.2e} "
                  f"{d[3]['zero_c'] / s[3]['zero_c']:10.2f} {d[3]['true_v'] / s[3]['true_v']:10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
