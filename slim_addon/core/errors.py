"""Exception types shared by the pure-numpy core."""

import struct


class SlimError(Exception):
    """Base class for every error the core raises on purpose."""


class SlimFormatError(SlimError):
    """A file (or in-memory model) is malformed: truncated, wrong magic,
    absurd counts, non-finite values, bad parents ... The message says what
    and where; readers never let a bare numpy/struct error escape."""


class SlimValidationError(SlimFormatError):
    """A model's arrays are inconsistent (names the node and the field)."""


class SlimInputError(SlimError):
    """User input that cannot be processed (empty scan, bad option ...)."""


class SlimCancelled(SlimError):
    """A long job was cancelled through its progress callback."""


class SlimReaderBug(SlimFormatError):
    """A reader failed on bytes it should have rejected by name: a bug in the
    reader, not a verdict on the file. Still a SlimFormatError, so the user
    sees one clean message; the fuzzer (slim_verify/fuzz.py) counts it as a
    failure, apart from the clean rejections."""


# What a reader's slicing, struct, json or numpy calls raise when it missed a
# check: each reader raises SlimFormatError itself for what it detects.
_UNEXPECTED = (ValueError, TypeError, KeyError, IndexError, OverflowError, MemoryError, struct.error)


def format_error(name: str, message: str) -> SlimFormatError:
    """'<file name>: <what is wrong>', the one shape of every reader error."""
    return SlimFormatError(f"{name}: {message}")


def decode_guarded(decode, data, name: str, kind: str):
    """decode(memoryview(data), name). The reader raises SlimFormatError for
    every malformed input it detects; anything else that escapes it is a
    reader bug, reported as SlimReaderBug (a SlimFormatError) naming it."""
    try:
        return decode(memoryview(data), name)
    except SlimFormatError:
        raise
    except _UNEXPECTED as exc:  # UnicodeDecodeError is a ValueError
        raise SlimReaderBug(f"{name}: the {kind} reader failed on this file ({type(exc).__name__}: {exc}); "
                            "this is a bug in the reader, please report it") from exc
