"""Making Blender's `gpu` module usable in background mode.

`import bpy` (and `blender -b`) starts without a GPU context; every gpu call
raises SystemError until Blender makes one, which a tiny Workbench render
does (once per process). With a UI the context exists: nothing to do.
"""

from __future__ import annotations

from ..core.errors import SlimError

_ready = False


def gpu_available() -> bool:
    """True once gpu calls work in this process."""
    import gpu

    try:
        gpu.types.GPUTexture((1, 1), format="RGBA8")
    except SystemError:
        return False
    return True


def ensure_gpu_context() -> None:
    """Make the gpu module usable; a no-op with a UI or when already done.

    In background mode this renders an 8x8 Workbench frame of the current
    scene and restores every render setting it touched. A scene without a
    camera gets a temporary one, removed afterwards."""
    global _ready
    if _ready:
        return
    import bpy

    from . import render_geometry

    if not bpy.app.background or gpu_available():
        _ready = True
        return
    scene = bpy.context.scene
    if scene is None:
        raise SlimError("cannot create a GPU context: there is no scene to render")
    render = scene.render
    saved = {name: getattr(render, name) for name in
             ("engine", "resolution_x", "resolution_y", "resolution_percentage", "use_border")}
    saved_camera = scene.camera
    temp_camera = None
    if scene.camera is None:
        data = bpy.data.cameras.new("slim_gpu_warmup")
        temp_camera = bpy.data.objects.new("slim_gpu_warmup", data)
        scene.collection.objects.link(temp_camera)
        scene.camera = temp_camera
    try:
        render.engine = "BLENDER_WORKBENCH"
        render.resolution_x = render.resolution_y = 8
        render.resolution_percentage = 100
        render.use_border = False
        with render_geometry.suspended():  # an 8x8 warm-up needs no render meshes
            bpy.ops.render.render(write_still=False)
    finally:
        for name, value in saved.items():
            setattr(render, name, value)
        scene.camera = saved_camera
        if temp_camera is not None:
            data = temp_camera.data
            bpy.data.objects.remove(temp_camera)
            bpy.data.cameras.remove(data)
    if not gpu_available():
        raise SlimError("the GPU is not available in background mode even after a Workbench render")
    _ready = True
