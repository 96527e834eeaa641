"""Render a saved file in Blender without the SLIM add-on (a farm worker).

argv: BLEND SIZE. The profile is clean (no extension installed, nothing
registered); opens BLEND, renders its current frame with its own settings and
writes plain.npy (row 0 on top) and result.json (whether anything of the
add-on was loaded, the SLIM object's faces).
"""

import sys

import bpy
import numpy as np

import blender_side

blend, size = sys.argv[1], int(sys.argv[2])
bpy.ops.wm.open_mainfile(filepath=blend)
scene = bpy.context.scene
scene.render.filepath = blender_side.out_path("plain.png")
bpy.ops.render.render(write_still=True)
image = bpy.data.images.load(scene.render.filepath)
pixels = np.array(image.pixels[:], dtype=np.float32).reshape(size, size, 4)[::-1]
np.save(blender_side.out_path("plain.npy"), pixels)
blender_side.write_json("result.json", {
    "blender": bpy.app.version_string,
    "addon_loaded": sorted(m for m in sys.modules if m.startswith("slim_addon") or (m.startswith("bl_ext.") and "slim" in m)),
    "object_slim_property": hasattr(bpy.types.Object, "slim"),
    "sphere_faces": len(bpy.data.objects["sphere"].data.polygons),
    "frame": scene.frame_current,
})
