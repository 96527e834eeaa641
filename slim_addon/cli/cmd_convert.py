"""`convert IN OUT [--reduce-cubics] [--quiet]`: between .slim and .slim2t,
by the files' extensions; --reduce-cubics replaces cubic nodes by quadrics
first (core/model/degree_reduction.py), with a progress bar on stderr."""

from __future__ import annotations

import sys

from ..core.formats.model_io import format_of, load_model, save_model


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("convert", help="convert between .slim and .slim2t",
                              description="Read IN and write OUT in the format of OUT's extension "
                                          "(.slim or .slim2t).  .slim2t keeps quadrics only, one user "
                                          "value (the node error) and no metadata.")
    p.add_argument("input", metavar="IN", help="a .slim or .slim2t file")
    p.add_argument("output", metavar="OUT", help="the file to write (.slim or .slim2t)")
    p.add_argument("--reduce-cubics", action="store_true",
                   help="replace each cubic node by its best quadric on its support before writing "
                        "(what .slim2t needs) and print the largest added error; without it a model "
                        "with cubic nodes cannot be written as .slim2t")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (--reduce-cubics)")
    p.set_defaults(run=run)


def run(args) -> int:
    out_format = format_of(args.output)  # before reading: a bad name fails fast
    model = load_model(args.input)
    if args.reduce_cubics:
        from ..api import reduce_cubics
        from .cmd_fit import ProgressBar

        bar = None if args.quiet else ProgressBar(sys.stderr)
        try:
            model, report = reduce_cubics(model, progress=bar)
        finally:
            if bar is not None:
                bar.close()
        print(report.summary())
    for warning in save_model(model, args.output):
        print(f"warning: {warning}", file=sys.stderr)
    note = ""
    if out_format == ".slim2t" and model.metadata:
        note = f" (dropped metadata: {', '.join(sorted(model.metadata))})"
    print(f"wrote {args.output}: {model.node_count} nodes{note}")
    return 0
