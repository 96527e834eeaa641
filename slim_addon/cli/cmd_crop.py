"""`crop MODEL -o OUT (--box CX CY CZ SX SY SZ | --mesh REGION.ply) [--remove]`:
keep (or, with --remove, drop) the leaves whose supports meet an
axis-aligned box or a closed mesh, with their ancestors
(core/model/crop.py). Regions are in the model's own coordinates."""

from __future__ import annotations

import sys

from ..core.errors import SlimInputError
from ..core.formats.model_io import format_of, load_model, save_model
from ..api import crop
from ..core.model.crop import BoxRegion, MeshRegion
from .arg_types import mesh_path, model_path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "crop", help="keep or remove the part of a model inside a box or a closed mesh",
        description="Keep the leaf nodes whose support spheres meet the region (or, with --remove, the "
                    "others) and their ancestors, and write the result.  Floors, tripods and stray "
                    "fragments of a scan go this way.")
    p.add_argument("model", metavar="MODEL", help="model file (.slim or .slim2t)")
    p.add_argument("-o", "--output", required=True, type=model_path, metavar="OUT",
                   help="the cropped model (.slim or .slim2t)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--box", nargs=6, type=float, metavar=("CX", "CY", "CZ", "SX", "SY", "SZ"),
                       help="an axis-aligned box: its centre and its full side lengths, in model units")
    where.add_argument("--mesh", type=mesh_path, metavar="REGION.ply",
                       help="a closed triangle mesh (.ply or .obj) in model coordinates")
    p.add_argument("--remove", action="store_true",
                   help="remove what meets the region instead of keeping it")
    p.set_defaults(run=run)


def region_of(args):
    """The BoxRegion or MeshRegion the arguments name."""
    if args.box is not None:
        return BoxRegion.from_center_size(args.box[:3], args.box[3:])
    from ..core.formats.scan_io import load_scan

    scan = load_scan(args.mesh)
    if not scan.is_mesh:
        raise SlimInputError(f"{args.mesh}: the region has no triangles (a crop mesh must be a closed mesh)")
    try:
        return MeshRegion(scan.points, scan.faces)
    except SlimInputError as exc:
        raise SlimInputError(f"{args.mesh}: {exc}") from None


def run(args) -> int:
    format_of(args.output)  # before reading: a bad name fails fast
    region = region_of(args)
    model = load_model(args.model)
    cropped, report = crop(model, region, keep_inside=not args.remove)
    for warning in save_model(cropped, args.output):
        print(f"warning: {warning}", file=sys.stderr)
    print(f"wrote {args.output}: {report.summary()}")
    return 0
