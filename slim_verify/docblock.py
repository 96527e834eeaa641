"""Generated blocks in hand-written pages: a make target owns the text
between two marker comments and rewrites it from its own run, the prose
around it stays the author's.

    <!-- BEGIN generated: make bench (bench/report.py) -->
    ...
    <!-- END generated -->

replace_block() swaps the inside of the named block (atomically: temporary
file, then rename) and fails loudly when the markers are missing or
doubled, so a page can never silently keep stale figures."""

from __future__ import annotations

import os
import re
from pathlib import Path

END = "<!-- END generated -->"


def begin_marker(name: str) -> str:
    return f"<!-- BEGIN generated: {name} -->"


def _span(text: str, name: str, path) -> tuple[int, int]:
    begin = begin_marker(name)
    starts = [m.start() for m in re.finditer(re.escape(begin), text)]
    if len(starts) != 1:
        raise ValueError(f"{path}: expected one '{begin}' marker, found {len(starts)}")
    inner = starts[0] + len(begin)
    end = text.find(END, inner)
    if end < 0:
        raise ValueError(f"{path}: '{begin}' has no '{END}' after it")
    return inner, end


def read_block(path, name: str) -> str:
    """The text inside the named block, without the blank lines that frame it."""
    text = Path(path).read_text(encoding="utf-8")
    inner, end = _span(text, name, path)
    return text[inner:end].strip("\n")


def replace_block(path, name: str, body: str) -> None:
    """Rewrite the named block of `path` with `body`, atomically."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    inner, end = _span(text, name, path)
    new = text[:inner] + "\n" + body.strip("\n") + "\n" + text[end:]
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(new, encoding="utf-8")
    os.replace(tmp, path)
