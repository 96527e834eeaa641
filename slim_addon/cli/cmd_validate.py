"""`validate MODEL`: exit 0 when the file reads and the model is consistent,
else exit 1 with the reason on stderr."""

from __future__ import annotations

import sys

from ..core.errors import SlimError
from ..core.formats.model_io import load_model


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("validate", help="check a model file (exit 0 valid, 1 invalid)",
                              description="Read a .slim or .slim2t file with every check the readers "
                                          "make (sizes, checksums, finite values, radii, degrees, "
                                          "parents); exit 0 if valid, 1 with the reason if not.")
    p.add_argument("model", metavar="MODEL", help="a .slim or .slim2t file")
    p.set_defaults(run=run)


def run(args) -> int:
    try:
        model = load_model(args.model)
    except SlimError as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 1
    print(f"valid: {args.model} ({model.node_count} nodes, {int(model.is_leaf.sum())} leaves)")
    return 0
