"""Keeping carrier meshes' node arrays in step with their vertices.

Apply Transform (or moving all points in Edit Mode) moves a carrier's
vertices but not its exact float64 arrays. After each depsgraph update the
handler below hands every updated, local SLIM mesh to
datablock.sync_carrier, which applies an affine move to the arrays and
refuses other edits with a message. This module writes data; the viewport
only reads it (viewport.py), and both handlers are registered from the one
table in blender/__init__.py.
"""

from __future__ import annotations

import sys

import bpy

from ..core.errors import SlimError
from . import datablock

# True while sync_carrier writes a carrier: its own update must not be synced again.
_writing = False


def updated_carriers(depsgraph) -> list:
    """The original (editable, not linked) SLIM meshes whose geometry changed."""
    meshes = [u.id.original for u in depsgraph.updates
              if u.is_updated_geometry and isinstance(u.id, bpy.types.Mesh) and datablock.is_slim_mesh(u.id)]
    return [m for m in meshes if m.library is None and not m.is_evaluated]


def on_depsgraph_update(_scene, depsgraph) -> None:
    global _writing
    if _writing:
        return
    for mesh in updated_carriers(depsgraph):
        _writing = True
        try:
            message = datablock.sync_carrier(mesh)
        except SlimError as exc:
            message = str(exc)
        finally:
            _writing = False
        if message:
            print(f"SLIM: {message}", file=sys.stderr)
