"""Exception types shared by the pure-numpy core."""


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
