"""In the real UI: capture the X screen, add a UV sphere away from the 3D
cursor, capture again, and report where a point on the sphere and a point far
from it appear on screen, plus the window and GPU, to result.json."""

import bpy

import blender_side

CENTRE = (2.0, 2.0, 0.0)  # off the axis lines and away from the 3D cursor
ON_SPHERE = (2.0, 2.0, 0.5)  # inside its silhouette, clear of the orange origin dot


def steps():
    yield 1.0  # let the first frames draw
    blender_side.screenshot("before")
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, location=CENTRE)
    yield 1.0
    blender_side.screenshot("after", png=True)  # the test checks the PNG too
    window = bpy.context.window_manager.windows[0]
    blender_side.write_json("result.json", {
        "blender": bpy.app.version_string,
        "background": bpy.app.background,
        "window": [window.width, window.height],
        "areas": sorted(area.type for area in window.screen.areas),
        "show_splash": bpy.context.preferences.view.show_splash,
        "sphere_px": blender_side.view3d_screen_position(ON_SPHERE),
        "far_point_px": blender_side.view3d_screen_position((-4.0, -4.0, 0.0)),
        **blender_side.gpu_info(),
    })


blender_side.run_gui_steps(steps)
