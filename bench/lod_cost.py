"""What one node costs the GPU passes: the figures behind core/lod/cost.py.

    .venv/bin/python -m bench.lod_cost [--repeat 5]

Times passes 1 and 2 (Blender's gpu module, the model's screen rectangle,
512x512) over subsets of one degree (quadric or cubic; leaves and inner
nodes) of the bunny fit (out/bench/models/bunny_fit.slim, written by
`make bench`) and of a synthetic torus, at five zooms, and fits per degree

    ms = nodes * per_node + fragments * per_fragment     (least squares,
                                                          relative error)

with fragments = sum over the nodes of (quad side in pixels + PAD_PIXELS)^2.
Prints both per degree, in us and in quadric fragments (cost.py's unit),
next to the NODE_COST and FRAGMENT_COST that cost.py holds. Figures only,
never asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

from bench import lod as lod_bench
from slim_addon.core.lod import cost

BUNNY = Path(__file__).resolve().parents[1] / "out" / "bench" / "models" / "bunny_fit.slim"
ZOOMS = (1.0, 2.0, 4.0, 10.0, 30.0)


def fragments(model, cam, ids) -> float:
    view, proj = cam.view_matrix(), cam.projection_matrix()
    depth = -(model.centers[ids] @ view[2, :3] + view[2, 3]) - model.radii[ids]
    side = 2.0 * model.radii[ids] * 0.5 * cam.height * abs(proj[1, 1]) / np.maximum(depth, 1e-9)
    return float(np.sum((side + cost.PAD_PIXELS) ** 2))


def measure(gpu, name, model, repeat: int) -> list[tuple]:
    degree = np.abs(np.asarray(model.degrees))
    groups = {}
    for part, mask in (("leaves", model.is_leaf), ("inner", ~model.is_leaf)):
        for d, label in ((2, "quadric"), (3, "cubic")):
            ids = np.flatnonzero(mask & ((degree <= 2) if d == 2 else (degree == 3)))
            if ids.size >= 50:
                groups[(part, label)] = ids
    rows = []
    gm = gpu.renderer.model(name, 0, model)
    for zoom in ZOOMS:
        cam = lod_bench.leaf_framing(model, 512, zoom=zoom)
        for (part, label), ids in groups.items():
            def frame():
                return gpu.renderer.render(gm, cam.view_matrix(), cam.projection_matrix(), 512, 512,
                                           node_ids=ids, timing=True, crop=True)["ms_per_pass"]
            frame()
            ms = statistics.median(sum(frame()[p] for p in ("pass1", "pass2")) for _ in range(repeat))
            rows.append((name, part, label, zoom, len(ids), fragments(model, cam, ids), ms))
            print(f"  {name} {part} {label} zoom {zoom:g}: {len(ids)} nodes, "
                  f"{rows[-1][5]:,.0f} fragments, {ms:.1f} ms", flush=True)
    gpu.release(name)
    return rows


def fit(rows) -> tuple[float, float]:
    """(us per node, us per fragment), least squares on relative error."""
    a = np.array([[r[4], r[5]] for r in rows], dtype=float)
    y = np.array([r[6] for r in rows], dtype=float)
    w = 1.0 / np.maximum(y, 1e-3)
    (per_node, per_fragment), *_ = np.linalg.lstsq(a * w[:, None], y * w, rcond=None)
    return per_node * 1e3, per_fragment * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    from slim_addon.core.formats.model_io import load_model
    from slim_verify.synthetic import rippled_torus

    gpu = lod_bench.GpuFrames()
    print(f"GPU: {gpu.device}")
    rows = []
    if BUNNY.exists():
        rows += measure(gpu, "bunny fit", load_model(BUNNY), args.repeat)
    else:
        print(f"(no {BUNNY}: run `make bench` once for the bunny fit)")
    rows += measure(gpu, "torus", rippled_torus((12, 5), 5), args.repeat)
    figures = {}
    for label in ("quadric", "cubic"):
        chosen = [r for r in rows if r[2] == label]
        if chosen:
            figures[label] = fit(chosen)
            print(f"{label}: {figures[label][0]:.2f} us per node, {figures[label][1]:.4f} us per fragment "
                  f"({len(chosen)} frames)")
    if "quadric" in figures:
        unit = figures["quadric"][1]
        for label, degree in (("quadric", 2), ("cubic", 3)):
            if label in figures:
                node, frag = figures[label]
                print(f"{label} in quadric fragments: node {node / unit:.1f} (cost.py NODE_COST "
                      f"{cost.NODE_COST[degree]:g}), fragment {frag / unit:.2f} (FRAGMENT_COST "
                      f"{cost.FRAGMENT_COST[degree]:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
