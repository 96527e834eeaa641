"""Regenerate the README walkthrough screenshots (docs/WALKTHROUGH.md).

    .venv/bin/python tools/make_screenshots.py [--zip EXTENSION.zip] [--out docs/images] [--raw DIR]

Builds the extension zip from the current sources (unless --zip is given),
runs tests/blender_scripts/walkthrough_gui.py in the Debian trixie Blender
4.3 GUI under Xvfb (install the zip, import, fit, shading, level of detail,
Convert to Mesh, save a .blend), then the same script in `blender -b` on
that .blend for slim.render_preview, and writes docs/images/walkthrough_*.png
(UI screenshots as palette PNGs, the render losslessly) and
docs/blender_viewport.png (the 3D view alone, losslessly: smooth shading
bands in a palette). Needs root and the chroot (`make gui-env`); `make
screenshots` runs it; about two minutes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

from slim_verify import blender_runner

SCRIPT = REPO / "tests" / "blender_scripts" / "walkthrough_gui.py"
IMAGES = REPO / "docs" / "images"
# Screenshot name -> published name; the render is published as rendered.
SHOTS = ("install", "import", "fit_dialog", "fit", "shading", "lod", "mesh")
RENDER = "walkthrough_render.png"
# The README's first picture: the "walkthrough_viewport" shot cropped to the 3D view.
VIEWPORT_SHOT, VIEWPORT = "walkthrough_viewport", REPO / "docs" / "blender_viewport.png"
MAX_WIDTH = 1280
PALETTE_COLOURS = 256  # UI screenshots keep their look in a palette, at a third of the size


def build_extension(out_zip: Path) -> Path:
    """The extension zip from the current sources, with Blender's own
    blender_ext.py from the bpy wheel in .venv (validate, then build)."""
    scripts = sorted((REPO / ".venv").glob("lib/python3.11/site-packages/bpy/*/scripts"))
    if not scripts:
        raise SystemExit("bpy is not installed in .venv: run `make venv`")
    cli = scripts[-1] / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts[-1] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    python = str(REPO / ".venv" / "bin" / "python")
    for command in (["validate", str(REPO)],
                    ["build", "--source-dir", str(REPO), "--output-filepath", str(out_zip)]):
        done = subprocess.run([python, str(cli), command[0], "--valid-tags", str(tags), *command[1:]],
                              capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise SystemExit(f"blender_ext.py {command[0]} failed:\n{done.stdout}\n{done.stderr}")
    return out_zip


def capture(extension_zip: Path, out_dir: Path, timeout: float = 240) -> dict:
    """Run the walkthrough (GUI session, then the background render) into
    `out_dir`; returns the GUI session's report with the render's under
    "render". Raises AssertionError with Blender's output when a run fails."""
    extension_zip = Path(extension_zip).resolve()
    gui = blender_runner.run_blender_gui(SCRIPT, extension_zip, out_dir=out_dir, binds=[extension_zip.parent],
                                         timeout=timeout).check()
    report = gui.json()
    report["gui_output"] = gui.stdout + gui.stderr
    render = blender_runner.run_blender(SCRIPT, extension_zip, "--render", report["blend"], out_dir=out_dir,
                                        binds=[extension_zip.parent], timeout=timeout).check()
    report["render"] = render.json("render.json")
    report["render_output"] = render.stdout + render.stderr
    # The operator's own report, as Blender prints it in background mode.
    report["render"]["message"] = next((line for line in render.stdout.splitlines()
                                        if line.startswith("Info: SLIM preview")), "")
    return report


def publish(raw_dir: Path, images_dir: Path = IMAGES, viewport: Path = VIEWPORT) -> list[Path]:
    """Downscale (to MAX_WIDTH at most) the captured shots into `images_dir`
    as walkthrough_NAME.png, UI screenshots palette-compressed and the render
    lossless; crop the viewport shot to its 3D view into `viewport`."""
    import json

    from PIL import Image

    images_dir.mkdir(parents=True, exist_ok=True)
    written = []
    jobs = [(raw_dir / f"walkthrough_{name}.png", images_dir / f"walkthrough_{name}.png", True, None)
            for name in SHOTS]
    jobs.append((raw_dir / RENDER, images_dir / RENDER, False, None))
    shots = json.loads((raw_dir / "result.json").read_text())["shots"]
    jobs.append((raw_dir / f"{VIEWPORT_SHOT}.png", viewport, False, shots[VIEWPORT_SHOT]["view_region"]))
    for source, path, palette, crop in jobs:
        with Image.open(source) as image:
            image = image.convert("RGBA" if image.mode in ("RGBA", "LA", "P") else "RGB")
            if crop is not None:
                x, top, width, height = crop
                image = image.crop((x, top, x + width, top + height))
            if image.width > MAX_WIDTH:
                image = image.resize((MAX_WIDTH, round(image.height * MAX_WIDTH / image.width)),
                                     Image.Resampling.LANCZOS)
            if palette:
                method = Image.Quantize.FASTOCTREE if image.mode == "RGBA" else Image.Quantize.MEDIANCUT
                image = image.quantize(PALETTE_COLOURS, method=method, dither=Image.Dither.NONE)
            path.parent.mkdir(parents=True, exist_ok=True)
            temp = path.with_name(path.name + ".tmp")
            image.save(temp, format="PNG", optimize=True)
            os.replace(temp, path)
            written.append(path)
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--zip", type=Path, help="extension zip to install (default: build one from the sources)")
    parser.add_argument("--out", type=Path, default=IMAGES, help="where the published PNGs go (default: docs/images)")
    parser.add_argument("--raw", type=Path, help="keep the full-size screenshots, the .blend and the reports here")
    args = parser.parse_args(argv)
    reason = blender_runner.chroot_missing_reason()
    if reason:
        print(f"make_screenshots: {reason}", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix="slim-walkthrough-") as temp:
        # The zip's folder is bound read-only into the chroot: keep it apart from the (writable) raw folder.
        (Path(temp) / "zip").mkdir()
        extension_zip = args.zip or build_extension(Path(temp) / "zip" / "slim_surfaces.zip")
        raw = args.raw or Path(temp) / "raw"
        report = capture(extension_zip, raw)
        viewport = VIEWPORT if args.out == IMAGES else args.out / VIEWPORT.name
        for path in publish(raw, args.out, viewport):
            print(f"{path.relative_to(REPO) if path.is_relative_to(REPO) else path}: {path.stat().st_size:,} bytes")
    for name, shot in report["shots"].items():
        slim = shot.get("slim")
        if slim:
            print(f"{name}: {slim['name']} nodes {slim['stats']['nodes']}, drawn {slim['stats']['drawn_nodes']}")
    print(f"render: {report['render']['message'] or 'no report from slim.render_preview'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
