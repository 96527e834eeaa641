"""argparse `type=` converters shared by the subcommands: a bad value is a
usage error (exit 2) with a message that names it."""

from __future__ import annotations

import argparse
import math


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def file_with_suffix(*suffixes: str):
    """A converter accepting file names that end in one of `suffixes`."""
    names = " or ".join(suffixes)

    def convert(text: str) -> str:
        if not text.lower().endswith(suffixes):
            raise argparse.ArgumentTypeError(f"expected a {names} file name, got {text!r}")
        return text

    return convert


model_path = file_with_suffix(".slim", ".slim2t")
mesh_path = file_with_suffix(".ply", ".obj")
json_path = file_with_suffix(".json")
