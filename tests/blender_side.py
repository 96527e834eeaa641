"""Helpers for the scripts that tests run inside Blender (see blender_runner).

Importable there as `import blender_side`. Results go back to the test as
files in the run's output folder, `$SLIM_OUT`.
"""

import json
import os
import subprocess
import sys
import traceback

import bpy


def out_path(name: str) -> str:
    """Path of a result file in the folder the test reads back."""
    return os.path.join(os.environ["SLIM_OUT"], name)


def write_json(name: str, data) -> None:
    path = out_path(name)
    with open(path + ".tmp", "w", encoding="utf-8") as stream:
        json.dump(data, stream, indent=1)
    os.replace(path + ".tmp", path)


def use_repo_trimesh() -> None:
    """Make `import trimesh` work in Blender's own Python (the 4.3 binary has
    none) from the wheel `make wheels` downloaded, without installing the
    extension. Pure Python, so it imports straight from the zip."""
    try:
        import trimesh  # noqa: F401
    except ImportError:
        wheels = os.path.join(os.environ["SLIM_REPO"], "wheels")
        sys.path.extend(os.path.join(wheels, name) for name in sorted(os.listdir(wheels)) if name.endswith(".whl"))


def gpu_warmup() -> None:
    """Make the `gpu` module usable in background mode: a tiny Workbench
    render creates Blender's GPU context. Restores the render settings.
    Does nothing with a UI, where the context already exists."""
    if not bpy.app.background:
        return
    render = bpy.context.scene.render
    saved = (render.engine, render.resolution_x, render.resolution_y, render.resolution_percentage)
    render.engine = "BLENDER_WORKBENCH"
    render.resolution_x = render.resolution_y = 8
    render.resolution_percentage = 100
    bpy.ops.render.render(write_still=False)
    render.engine, render.resolution_x, render.resolution_y, render.resolution_percentage = saved


def gpu_info() -> dict:
    import gpu

    return {
        "backend": gpu.platform.backend_type_get(),
        "renderer": gpu.platform.renderer_get(),
        "vendor": gpu.platform.vendor_get(),
        "version": gpu.platform.version_get(),
    }


def redraw_all() -> None:
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            area.tag_redraw()


def screenshot(name: str, png: bool = False) -> str:
    """Capture the whole X screen (Xvfb) with ImageMagick into the output
    folder as NAME.ppm (8-bit binary), which the test reads with
    blender_runner.read_ppm; with `png`, also as NAME.png (for pages and
    published images: the PNG encoding took 0.55 s of the 0.65 s that a
    capture cost, so only captures that are kept as pictures pay for it).
    Blender's own screenshot operator gives black images under Xvfb.
    Returns the path of what was written last (the PNG with `png`)."""
    ppm = out_path(name + ".ppm")
    subprocess.run(["import", "-window", "root", "-depth", "8", ppm], check=True, timeout=60)
    if not png:
        return ppm
    subprocess.run(["convert", ppm, out_path(name + ".png")], check=True, timeout=60)
    return out_path(name + ".png")


def screen_pixel(name: str, x: int, y: int) -> list[int]:
    """RGB (0..255) of the screen pixel (x, y from the top-left) in the
    screenshot NAME (its .ppm)."""
    import re

    with open(out_path(name + ".ppm"), "rb") as fh:
        data = fh.read()
    head = re.match(rb"P6\s+(\d+)\s+(\d+)\s+255\s", data)
    if head is None:
        raise RuntimeError(f"{name}.ppm is not an 8-bit binary PPM")
    at = head.end() + 3 * (y * int(head.group(1)) + x)
    return list(data[at:at + 3])


def view3d_screen_position(point) -> list[int] | None:
    """Where the world-space `point` appears on the X screen in the first 3D
    view: [x, y] in pixels from the screen's top-left corner (as in the
    screenshot arrays), or None when it is behind the view."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    window = bpy.context.window_manager.windows[0]
    for area in window.screen.areas:
        if area.type != "VIEW_3D":
            continue
        region = next(r for r in area.regions if r.type == "WINDOW")
        xy = location_3d_to_region_2d(region, area.spaces.active.region_3d, point)
        if xy is None:
            return None
        # Region coordinates start at the window's bottom-left corner.
        return [int(round(region.x + xy.x)), int(round(window.height - 1 - (region.y + xy.y)))]
    raise RuntimeError("no 3D view on screen")


def wait_until(done, limit: float = 60.0, step: float = 0.25):
    """For run_gui_steps' generators: `yield from wait_until(pred)` yields
    until pred() is true or `limit` seconds passed (the main loop runs,
    modal operators progress). Returns whether pred() became true."""
    waited = 0.0
    while not done() and waited < limit:
        yield step
        waited += step
    return bool(done())


def run_gui_steps(steps) -> None:
    """Drive a GUI session from a generator: `steps()` runs on Blender's main
    loop through bpy.app.timers and yields the seconds to wait before it
    continues (redraws happen in between). When it returns, Blender quits
    with exit code 0; if it raises, the traceback goes to stderr and the
    process exits with code 1, so the test sees the failure."""
    generator = steps()

    def tick():
        try:
            delay = next(generator)
        except StopIteration:
            bpy.ops.wm.quit_blender()
            return None
        except BaseException:
            traceback.print_exc()
            sys.stderr.flush()
            os._exit(1)
        redraw_all()
        return float(delay or 0.1)

    bpy.app.timers.register(tick, first_interval=0.5)
