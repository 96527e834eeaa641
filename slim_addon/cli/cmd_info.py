"""`info MODEL [--json]`: counts, levels, degrees, bounds and metadata of a model."""

from __future__ import annotations

import json

import numpy as np

from ..core.formats.model_io import format_of, load_model
from ..core.model import SlimModel


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("info", help="describe a .slim or .slim2t model",
                              description="Node, leaf and level counts, degrees, bounding box, "
                                          "orientation, errors and metadata of a model.")
    p.add_argument("model", metavar="MODEL", help="a .slim or .slim2t file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(run=run)


def describe(model: SlimModel) -> dict:
    """The facts `info` prints, as plain JSON-ready values."""
    n = model.node_count
    leaf = model.is_leaf
    levels = model.levels
    per_level = np.bincount(levels, minlength=1).tolist() if n else []
    lo, hi = model.bounds()
    leaf_lo, leaf_hi = model.bounds(leaves_only=True)
    leaf_err = model.errors[leaf]
    return {
        "nodes": n,
        "leaves": int(leaf.sum()),
        "roots": int(np.sum(model.parents < 0)),
        "levels": len(per_level),
        "nodes_per_level": per_level,
        "degrees": {str(d): int(np.sum(model.degrees == d)) for d in (1, 2, 3)},
        "oriented": bool(model.oriented),
        "colors": model.colors is not None,  # node colours from a coloured scan (.slim 1.1)
        "bounds": {"min": lo.tolist(), "max": hi.tolist()},
        "leaf_bounds": {"min": leaf_lo.tolist(), "max": leaf_hi.tolist()},
        "radius": {"min": float(model.radii.min()), "max": float(model.radii.max())} if n else None,
        "leaf_errors": ({"max": float(leaf_err.max()), "mean": float(leaf_err.mean()),
                         "rms": float(np.sqrt(np.mean(leaf_err ** 2)))} if leaf_err.size else None),
        "metadata": model.metadata,
    }


def run(args) -> int:
    model = load_model(args.model)
    facts = {"path": args.model, "format": format_of(args.model).lstrip("."), **describe(model)}
    if args.json:
        print(json.dumps(facts, indent=2, default=str))
        return 0
    print(_text(facts))
    return 0


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.6g}" for x in v) + ")"


def _text(f: dict) -> str:
    lines = [
        f"model      {f['path']} ({f['format']})",
        f"nodes      {f['nodes']}   leaves {f['leaves']}   roots {f['roots']}   levels {f['levels']}",
        f"per level  {', '.join(str(c) for c in f['nodes_per_level']) or '-'}",
        "degrees    " + "   ".join(f"{d}: {c}" for d, c in f["degrees"].items()),
        f"oriented   {'yes' if f['oriented'] else 'no'}   colours {'yes' if f['colors'] else 'no'}",
        f"bounds     {_vec(f['bounds']['min'])} .. {_vec(f['bounds']['max'])}   (all supports)",
        f"leaves     {_vec(f['leaf_bounds']['min'])} .. {_vec(f['leaf_bounds']['max'])}",
    ]
    if f["radius"]:
        lines.append(f"radii      {f['radius']['min']:.6g} .. {f['radius']['max']:.6g}")
    if f["leaf_errors"]:
        e = f["leaf_errors"]
        lines.append(f"leaf error max {e['max']:.6g}   mean {e['mean']:.6g}   rms {e['rms']:.6g}")
    meta = json.dumps(f["metadata"], sort_keys=True, default=str)
    lines.append(f"metadata   {meta if len(meta) <= 400 else meta[:397] + '...'}")
    return "\n".join(lines)
