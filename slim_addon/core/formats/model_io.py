"""Load and save SLIM models by file extension, with atomic writes.

    load_model(path) -> SlimModel        .slim or .slim2t; SlimFormatError only
    save_model(model, path)              .slim or .slim2t; never a half-written file
    model_from_bytes / model_to_bytes    the same without the file system
    atomic_write_bytes(path, data)       temp file in the target folder + os.replace
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from . import slim as format_slim, slim2t as format_slim2t
from ..errors import SlimFormatError, SlimInputError
from ..model import SlimModel

# extension -> (decode(bytes, name), encode(model))
FORMATS = {
    ".slim": (format_slim.decode, format_slim.encode),
    ".slim2t": (format_slim2t.decode, format_slim2t.encode),
}


def format_of(path: str | os.PathLike) -> str:
    """The format key ('.slim' or '.slim2t') of a path, by its extension."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise SlimInputError(f"{os.fspath(path)}: unsupported model extension {ext or '(none)'!r} "
                             f"(expected {' or '.join(FORMATS)})")
    return ext


def model_from_bytes(data: bytes, fmt: str, name: str = "<bytes>") -> SlimModel:
    if fmt not in FORMATS:
        raise SlimInputError(f"unknown model format {fmt!r} (expected {' or '.join(FORMATS)})")
    return FORMATS[fmt][0](data, name)


def model_to_bytes(model: SlimModel, fmt: str) -> bytes:
    if fmt not in FORMATS:
        raise SlimInputError(f"unknown model format {fmt!r} (expected {' or '.join(FORMATS)})")
    return FORMATS[fmt][1](model)


def load_model(path: str | os.PathLike) -> SlimModel:
    """Read and validate a model; any problem (including a missing or
    unreadable file) is a SlimFormatError naming the file."""
    name = os.fspath(path)
    try:
        fmt = format_of(path)
    except SlimInputError as exc:
        raise SlimFormatError(str(exc)) from None
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except IsADirectoryError:
        raise SlimFormatError(f"{name}: is a directory, not a model file") from None
    except OSError as exc:
        raise SlimFormatError(f"{name}: cannot read: {exc.strerror or exc}") from None
    return model_from_bytes(data, fmt, name)


def save_model(model: SlimModel, path: str | os.PathLike) -> list[str]:
    """Write a model in the format its extension names (validated first).
    Returns warnings about precision the format loses (empty for .slim)."""
    fmt = format_of(path)
    data = model_to_bytes(model, fmt)
    atomic_write_bytes(path, data)
    return format_slim2t.precision_warnings(model) if fmt == ".slim2t" else []


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to a temporary file next to `path`, then rename it over
    `path`: readers see the old file or the complete new one, never a part."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise SlimInputError(f"{os.fspath(path)}: folder {os.fspath(folder)} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _new_file_mode(target: Path) -> int:
    # mkstemp makes 0600 files; keep the old file's mode, or the usual
    # 0666 & ~umask for a new one.
    try:
        return target.stat().st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask
