"""`render MODEL -o IMAGE.png`: draw a SLIM model to a PNG (and buffers).

    render MODEL -o IMAGE.png [--backend cpu|gpu] [--size W H]
           [--camera CAMERA.json] [--buffers OUT.npz]
           [--shading studio|normal|flat|solid] [--stats STATS.json]
           [--lod | --no-lod] [--lod-pixels P] [--lod-mode error|radius]
           [--lod-normal-degrees D] [--lod-cost | --no-lod-cost]
           [--repeat N] [--no-colors]

The cpu backend is the float64 reference ray caster (core/render/raycast.py);
the gpu backend is blender/gpu_backend.py (both through api.render_with_stats).  Both write the same PNG and the
same .npz buffers (docs/RENDERING.md), row 0 at the top of the image.
A model fitted to a coloured scan is shaded (cpu backend) with its blended
node colours instead of the base colour; `--no-colors` draws the base
colour.  `--repeat N` (gpu) draws the same frame N times the way the 3D view does,
frame cache included, and adds `ms_frames` (each frame's ms) to the stats.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

from ..core import defaults
from ..core.render.options import SHADING_MODES

BUFFER_KEYS = ("mask", "depth", "position", "normal", "color", "weight")
MAX_SIDE = 16384


def _side(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must be an integer, got {text!r}") from None
    if not 1 <= value <= MAX_SIDE:
        raise argparse.ArgumentTypeError(f"image size must be 1..{MAX_SIDE}, got {value}")
    return value


def _path_with(suffix: str):
    def check(text: str) -> str:
        if not text.lower().endswith(suffix):
            raise argparse.ArgumentTypeError(f"expected a {suffix} file name, got {text!r}")
        return text
    return check


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("render", help="render a SLIM model to a PNG (and raw buffers)",
                              description="Render a .slim/.slim2t model with the CPU reference "
                                          "ray caster or the GPU passes.")
    p.add_argument("model", help="model file (.slim or .slim2t)")
    p.add_argument("-o", "--output", required=True, type=_path_with(".png"), help="output PNG")
    p.add_argument("--backend", choices=("cpu", "gpu"), default="cpu",
                   help="cpu: float64 reference ray caster; gpu: Blender gpu passes")
    p.add_argument("--size", nargs=2, type=_side, metavar=("W", "H"), default=(512, 512),
                   help="image size in pixels (default 512 512)")
    p.add_argument("--camera", help="camera JSON (default: frame the model's bounding sphere)")
    p.add_argument("--buffers", type=_path_with(".npz"),
                   help="write mask, depth, position, normal, color, weight to this .npz")
    p.add_argument("--shading", choices=SHADING_MODES, default=defaults.SHADING,
                   help="studio: the add-on's key and fill light; normal: normals as colours; flat: the base "
                        "colour unlit; solid: Blender's Solid-mode Studio lighting with its Default studio light")
    p.add_argument("--stats", type=_path_with(".json"), help="write timings and counts to this JSON")
    p.add_argument("--lod", action=argparse.BooleanOptionalAction, default=False,
                   help="draw a level-of-detail cut of the hierarchy instead of all leaves, culled to "
                        "the view (default: --no-lod, all leaves)")
    p.add_argument("--lod-pixels", type=_positive_pixels, metavar="P",
                   help=f"LOD threshold in pixels (default: {defaults.LOD_ERROR_PIXELS:g} for --lod-mode error, "
                        f"{defaults.LOD_RADIUS_PIXELS:g} for radius)")
    p.add_argument("--lod-mode", choices=("error", "radius"), default="error",
                   help="LOD stops at nodes whose projected fit error (error) or support radius "
                        "(radius) is below the threshold")
    p.add_argument("--lod-normal-degrees", type=_angle, metavar="D", default=defaults.LOD_NORMAL_DEGREES,
                   help="LOD shading bound: a node stands in for its subtree only where its normals stay "
                        f"within D degrees of its leaves' (default {defaults.LOD_NORMAL_DEGREES:g}; 180: no bound)")
    p.add_argument("--lod-cost", action=argparse.BooleanOptionalAction, default=defaults.LOD_WEIGH_COST,
                   help="LOD cost bound: a node stands in only where drawing it costs the GPU passes no more "
                        "than drawing its leaves (default: on; --no-lod-cost drops it)")
    p.add_argument("--repeat", type=_frames, default=1, metavar="N",
                   help="gpu: draw the same frame N times through the viewport's path (frame cache "
                        "included) and add the per-frame times, ms_frames, to the stats (default 1)")
    p.add_argument("--colors", action=argparse.BooleanOptionalAction, default=True,
                   help="cpu: shade with the model's scan colours when it has them (default); "
                        "--no-colors draws the base colour")
    p.set_defaults(run=run)


def _frames(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--repeat must be a whole number of frames, got {text!r}") from None
    if not 1 <= value <= 10_000:
        raise argparse.ArgumentTypeError(f"--repeat must be 1..10000 frames, got {value}")
    return value


def _angle(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an angle in degrees: {text!r}") from None
    if not (0.0 <= value <= 180.0):
        raise argparse.ArgumentTypeError(f"the LOD normal bound must be 0..180 degrees, got {text}")
    return value


def _positive_pixels(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"LOD threshold must be a number of pixels, got {text!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"LOD threshold must be a finite number of pixels > 0, got {text!r}")
    return value


def run(args) -> int:
    from .. import api
    from ..core.errors import SlimInputError
    from ..core.formats.image import write_png
    from ..core.render.camera import Camera

    t_start = time.perf_counter()
    for path in (args.output, args.buffers, args.stats):
        folder = os.path.dirname(os.path.abspath(path)) if path else None
        if folder and not os.path.isdir(folder):
            raise SlimInputError(f"{path}: folder {folder} does not exist")
    model = api.load(args.model).validate()
    width, height = args.size
    if args.camera:
        camera = Camera.load(args.camera, width, height)
    else:
        center, radius = model.bounding_sphere()
        camera = Camera.framing(center, radius, width, height)
    node_ids, cut_stats = None, {}
    if args.lod:
        from ..core.lod.cut import LodCutter, LodSettings

        settings = LodSettings(mode=args.lod_mode, pixels=args.lod_pixels, normal_degrees=args.lod_normal_degrees,
                               weigh_cost=args.lod_cost)
        cut = LodCutter(model).cut(camera, settings)
        node_ids = cut.node_ids
        cut_stats = {"cut_ms": cut.cut_ms, "lod": {**cut.stats(), "pixels": settings.threshold,
                                                   "normal_degrees": settings.normal_degrees,
                                                   "weigh_cost": settings.weigh_cost}}

    if args.repeat != 1 and args.backend != "gpu":
        raise SlimInputError("--repeat draws viewport frames: it needs --backend gpu")
    repeat = {"repeat": args.repeat} if args.repeat != 1 else {}
    buffers, stats = api.render_with_stats(model, camera, backend=args.backend, shading=args.shading,
                                           node_ids=node_ids, colors=args.colors, **repeat)
    stats = dict(stats)
    stats.update(cut_stats)
    stats.setdefault("nodes", model.node_count)

    write_png(args.output, buffers["color"])
    if args.buffers:
        _write_atomic(args.buffers, lambda fh: np.savez_compressed(
            fh, **{key: buffers[key] for key in BUFFER_KEYS if key in buffers}))
    if args.stats:
        stats["ms_wall"] = (time.perf_counter() - t_start) * 1e3
        text = json.dumps(_plain(stats), indent=2) + "\n"
        _write_atomic(args.stats, lambda fh: fh.write(text.encode("utf-8")))
    hit = int(np.count_nonzero(buffers["mask"]))
    print(f"{args.output}: {width}x{height}, {hit} surface pixels, "
          f"{stats.get('drawn_nodes', '?')} of {model.node_count} nodes drawn ({args.backend})")
    return 0


def _write_atomic(path: str, write) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _plain(value):
    """JSON-safe copies of numpy scalars and containers."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
