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


# Everything a reader's slicing, struct, json or numpy calls can raise on bad bytes.
_DECODE_ERRORS = (ValueError, TypeError, KeyError, IndexError, OverflowError, MemoryError, struct.error)


def format_error(name: str, message: str) -> SlimFormatError:
    """'<file name>: <what is wrong>', the one shape of every reader error."""
    return SlimFormatError(f"{name}: {message}")


def decode_guarded(decode, data, name: str, kind: str):
    """decode(memoryview(data), name), with a safety net: any other error a
    malformed file provokes still comes out as SlimFormatError."""
    try:
        return decode(memoryview(data), name)
    except SlimFormatError:
        raise
    except _DECODE_ERRORS as exc:  # UnicodeDecodeError is a ValueError
        raise format_error(name, f"malformed {kind} file ({type(exc).__name__}: {exc})") from None
