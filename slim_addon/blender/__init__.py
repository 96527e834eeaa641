"""Blender glue: data block, operators, panels, draw handler, GPU passes.

The single place where classes and handlers are registered."""


def register():
    pass


def unregister():
    pass
