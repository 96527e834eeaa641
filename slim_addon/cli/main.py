"""`python -m slim_addon SUBCOMMAND ...`

Each subcommand lives in its own module of this package exposing
`add_parser(subparsers)` (which must call `set_defaults(run=...)`) and a
`run(args) -> int`.  Errors the core raises on purpose (SlimError and
subclasses) become one line on stderr and exit code 1; bad usage exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..core.errors import SlimError

# Subcommand modules, in the order `--help` lists them.
COMMANDS = ("info", "validate", "convert", "render", "fit", "polygonize", "crop", "demo", "stability")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no traceback
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m slim_addon", description="SLIM surfaces: fit, convert, render, polygonize.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        try:
            module = importlib.import_module(f".cmd_{name}", __package__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.cmd_{name}":
                raise
            continue  # subcommand not built yet
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SlimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
