"""Helpers for the in-process bpy tests (`from bpy_inprocess.bpy_lane import ...`)."""

from __future__ import annotations

import bpy

FIELDS = ("centers", "radii", "degrees", "coeffs", "parents", "errors")


def operator_call(op, *args, **kwargs) -> tuple[set, str]:
    """(result, error text) of an operator call: a script's call raises
    RuntimeError with the message when the operator reports an ERROR."""
    try:
        return set(op(*args, **kwargs)), ""
    except RuntimeError as exc:
        return {"CANCELLED"}, str(exc)


def make_active(obj) -> None:
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def model_diff(a, b) -> list[str]:
    """Names of the fields of two models that differ in bits, shape or
    dtype, and "oriented" / "metadata"; [] when they are the same."""
    out = [f for f in FIELDS
           if not (getattr(a, f).dtype == getattr(b, f).dtype and getattr(a, f).shape == getattr(b, f).shape
                   and getattr(a, f).tobytes() == getattr(b, f).tobytes())]
    if a.oriented != b.oriented:
        out.append("oriented")
    if a.metadata != b.metadata:
        out.append("metadata")
    return out


def import_sample(path: str):
    """Run the import operator as the UI would; the new active object."""
    assert bpy.ops.import_scene.slim('EXEC_DEFAULT', True, filepath=path) == {'FINISHED'}
    return bpy.context.view_layer.objects.active


def data_counts() -> dict:
    return {name: len(getattr(bpy.data, name)) for name in ("objects", "meshes", "collections", "images")}
