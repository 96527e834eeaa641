"""Operator polls shared by the SLIM operators: the active object must be a
SLIM surface (and, for edits, Blender must be in Object Mode), with the
reason in the tooltip of the greyed-out button (poll_message_set)."""

from __future__ import annotations

from . import datablock


def active_slim_poll(cls, context, not_slim: str, needs_object_mode: str | None = None) -> bool:
    """Whether `cls` can run on the active object; else sets the message:
    `not_slim` when it is no SLIM surface, `needs_object_mode` (when given)
    outside Object Mode."""
    if not datablock.is_slim_object(context.active_object):
        cls.poll_message_set(not_slim)
        return False
    if needs_object_mode is not None and context.mode != 'OBJECT':
        cls.poll_message_set(needs_object_mode)
        return False
    return True
