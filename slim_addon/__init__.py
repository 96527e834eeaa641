"""SLIM Surfaces: fit, import, preview and render Sparse Low-degree IMplicit
surfaces.  `core/` is pure numpy (no bpy); `blender/` is the Blender glue;
`api.py` is the scripting API that the operators and the CLI call
(`from slim_addon import api`).

Importing this package never imports bpy, so the CLI (`python -m slim_addon`)
and the core run anywhere; register()/unregister() pull in the Blender layer.
"""


def register():
    from .blender import register as _register

    _register()


def unregister():
    from .blender import unregister as _unregister

    _unregister()
