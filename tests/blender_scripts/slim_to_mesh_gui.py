"""Convert to Mesh as the menu runs it (Blender 4.3 GUI under Xvfb): modal,
polygonizing in a worker thread while the UI keeps drawing, then a new mesh
object; a second, finer run is cancelled through the running operator's job
(what Esc does). Writes result.json for tests/test_blender_to_mesh.py.
"""

import os
import sys

import bpy

import blender_side
from slim_integration import import_file, load_addon, sample

load_addon("repo")
report = {}


def view3d():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return window, area, region


def steps():
    # (no fresh_file(): loading a file would drop the timer driving these steps)
    slim = import_file(sample("torus.slim"))
    window, area, region = view3d()
    with bpy.context.temp_override(window=window, area=area, region=region):
        started = bpy.ops.object.slim_to_mesh('INVOKE_DEFAULT', resolution=0.01)
    modal = [op.bl_idname for op in getattr(window, "modal_operators", [])]
    yield from blender_side.wait_until(lambda: "torus_mesh" in bpy.data.objects)
    made = bpy.data.objects.get("torus_mesh")
    report["modal"] = {"started": sorted(started), "modal_operators": modal,
                       "faces": len(made.data.polygons) if made else 0}

    # A finer run, cancelled while it works.
    bpy.context.view_layer.objects.active = slim
    count = len(bpy.data.objects)
    with bpy.context.temp_override(window=window, area=area, region=region):
        started = bpy.ops.object.slim_to_mesh('INVOKE_DEFAULT', resolution=0.002)
    yield 0.5
    running = [op for op in getattr(window, "modal_operators", []) if op.bl_idname == "OBJECT_OT_slim_to_mesh"]
    job = getattr(running[0], "_job", None) if running else None
    if job is not None:
        job.cancel_requested = True  # as the modal handler does on Esc
    stopped = yield from blender_side.wait_until(lambda: not any(op.bl_idname == "OBJECT_OT_slim_to_mesh"
                                                                 for op in getattr(window, "modal_operators", [])))
    report["cancel"] = {"started": sorted(started), "job_reachable": job is not None,
                        "stopped": stopped, "new_objects": len(bpy.data.objects) - count,
                        "error": type(job.error).__name__ if job is not None else None}
    blender_side.write_json("result.json", report)


blender_side.run_gui_steps(steps)
