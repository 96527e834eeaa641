"""The scripting API: what the operators and the CLI do, as functions.

From plain Python (no Blender needed):

    from slim_addon import api
    model = api.fit("bunny.ply")                 # or an (N, 3) array, or a Scan
    api.save(model, "bunny.slim")
    mesh = api.to_mesh(model)                    # .vertices, .faces, .normals
    buffers = api.render(model, size=(256, 256))  # "mask", "depth", "normal", "color", ...

Inside Blender (`blender -b --python script.py`, or the Python console):

    obj = api.add_to_scene(bpy.context, api.load("torus.slim"), "torus")
    same = api.model_of(obj)                     # bit for bit

The operators (fit, convert to mesh, import, export, render preview) call
these functions, so a script and a click give the same result. Defaults come
from core/defaults.py, like the CLI's and the add-on's. Importing this module
never imports bpy; only the Blender-side functions below need it.
"""

from __future__ import annotations

import os

import numpy as np

from .core import defaults
from .core.errors import SlimInputError
from .core.formats.model_io import load_model, save_model
from .core.formats.scan_io import Scan, load_scan, scan_from_arrays
from .core.model import SlimModel

__all__ = ["load", "save", "reduce_cubics", "crop", "fit", "fit_report", "to_mesh", "render_mesh", "render",
           "render_with_stats", "model_of", "add_to_scene", "points_of", "fit_object", "add_mesh_to_scene", "render_scene"]


# ------------------------------------------------------------ plain Python
def load(path: str | os.PathLike) -> SlimModel:
    """Read a .slim or .slim2t file (validated); SlimFormatError names the problem."""
    return load_model(path)


def save(model: SlimModel, path: str | os.PathLike) -> list[str]:
    """Write `model` atomically in the format of `path`'s extension; returns
    the warnings (e.g. what .slim2t cannot hold)."""
    return save_model(model, path)


def reduce_cubics(model: SlimModel, progress=None):
    """Each cubic node replaced by its best quadric on its support (what
    .slim2t and the authors' viewer hold): (new model, ReductionReport), the
    report's summary() giving the largest added error in model units and
    tolerances. progress(fraction, message) may raise to cancel."""
    from .core.model.degree_reduction import reduce_cubics as reduce

    return reduce(model, progress=progress)


def crop(model: SlimModel, region, *, keep_inside: bool = True):
    """(cropped model, CropReport): keep (keep_inside=False: remove) the
    leaves whose supports meet `region` (core.model.crop.BoxRegion or
    MeshRegion, or a 4x4 matrix mapping the cube [-1, 1]^3 into model
    space), with all their ancestors, as one valid hierarchy."""
    from .core.model.crop import crop as crop_model

    return crop_model(model, region, keep_inside=keep_inside)


def fit(source, *, normals=None, faces=None, colors=None, tolerance: float = defaults.FIT_TOLERANCE,
        relative: bool = True, max_degree: int = defaults.FIT_MAX_DEGREE, progress=None,
        workers: int | None = 1, tile_points: int | None = None, runner=None, **options) -> SlimModel:
    """Fit a SLIM surface to a scan.

    source: a scan file's path (PLY, OBJ, STL, OFF, GLB, XYZ, PTS), a Scan,
    or an (N, 3) array of points with optional `normals` (N, 3) and
    triangle `faces` (F, 3) and linear RGB `colors` (N, 3) in [0, 1]; a
    scan file's vertex colours (PLY RGB, XYZ/PTS colour columns) are read
    for you. A scan with colours gives every node a colour (model.colors,
    kept by .slim, the renderers and the render mesh). tolerance: the largest fit error, a fraction of
    the bounding-box diagonal (relative=True) or model units. progress:
    progress(fraction, message), which cancels by raising SlimCancelled.
    A scan of more than `tile_points` points (default core/fit/tiles.py's
    TILE_POINTS) is fitted in overlapping tiles merged into one hierarchy
    (docs/SCALING.md), on `workers` processes (None: every core; a script
    using more than 1 needs an `if __name__ == "__main__":` guard) or on
    `runner` (e.g. the CLI's Dask ClusterRunner); every runner gives the same
    nodes. Other keywords are core FitOptions fields (max_level, coverage, ...)."""
    from .core.fit import FitOptions
    from .core.fit.parallel import fit_scaled

    if isinstance(source, (str, os.PathLike, Scan)):
        if normals is not None or faces is not None or colors is not None:
            raise SlimInputError("normals, faces and colors go with an array of points, not with a file or a Scan")
        scan = source if isinstance(source, Scan) else load_scan(source)
    else:
        scan = scan_from_arrays(source, normals, faces, colors)
    try:
        fit_options = FitOptions(tolerance=tolerance, relative=relative, max_degree=int(max_degree), **options)
    except TypeError as exc:
        raise SlimInputError(f"bad fit option: {exc}") from None
    return fit_scaled(scan, fit_options, progress, workers=workers, tile_points=tile_points, runner=runner)


def fit_report(model: SlimModel, points, normals=None, both_sides: bool = True) -> dict:
    """How far the RENDERED surface of a fitted `model` is from the scan's
    points (docs/RENDERING.md): {"rms", "p99", "max", "mean", "count",
    "unmatched", "worst"} in model units, measured along each point's normal
    line (normals estimated when not given); unmatched: no surface within 32
    tolerances; worst: the farthest point's index, position and distance.
    both_sides=False ignores surface behind the points."""
    from .core.fit import metrics
    from .core.fit.normals import estimate_normals

    points = np.asarray(points, dtype=np.float64)
    if normals is None:  # the metric needs a line per point; its sign does not matter
        normals, _ = estimate_normals(points)
    tolerance = float(model.metadata.get("fit", {}).get("tolerance", defaults.FIT_TOLERANCE * model.diagonal()))
    distances = metrics.surface_distances(model, points, normals, tolerance, both_sides=both_sides)
    return metrics.summarize(distances, points)


def to_mesh(model, *, resolution: float = defaults.MESH_RESOLUTION, relative: bool = True,
            adaptive: bool = False, tolerance: float | None = None, progress=None):
    """A watertight triangle mesh of the surface of `model` (a SlimModel,
    oriented first when it is not, or a core.mesh.SlimField): a
    core.mesh.PolygonMesh with `vertices` (V, 3) float64, `faces` (F, 3)
    int64, unit `normals` (V, 3) from the gradient, `stats` and
    `topology()`. resolution: the lattice cell edge, a fraction of the diagonal (relative=True) or model units;
    adaptive: split edges whose midpoint strays farther than `tolerance`
    (model units; default a hundredth of the cell) from the surface."""
    from .core.mesh import polygonize

    return polygonize(model, resolution, relative=relative, adaptive=adaptive, tolerance=tolerance,
                      progress=progress)


def render_mesh(model: SlimModel, resolution: float | None = None, *, progress=None):
    """Lean render geometry of `model` (what F12 renders): a
    core.mesh.render_mesh.RenderMesh with vertices, faces, normals, cell_size,
    expected_error (model units, measured on the mesh), seconds, stats and
    `colors` (V, 3) linear RGB blended from the node colours, or None.
    resolution: the lattice cell as a fraction of the bounding-box diagonal
    (default defaults.RENDER_RESOLUTION)."""
    from .core.mesh.render_mesh import build_render_mesh

    return build_render_mesh(model, resolution, progress=progress)


def render_with_stats(model: SlimModel, camera=None, size: tuple[int, int] = (512, 512), *,
                      backend: str = "cpu", shading: str = defaults.SHADING,
                      base_color=defaults.BASE_COLOR, node_ids=None, repeat: int = 1,
                      colors: bool = True) -> tuple[dict, dict]:
    """render() and its timings and counts. repeat > 1 (gpu only) draws the
    same frame that many times through the viewport's code path, frame cache
    included, and adds the per-frame times `ms_frames` to the stats."""
    from .core.render import Camera, RenderOptions

    if backend not in ("cpu", "gpu"):
        raise SlimInputError(f"backend must be 'cpu' or 'gpu', got {backend!r}")
    if repeat != 1 and backend != "gpu":
        raise SlimInputError("repeat draws viewport frames: it needs backend='gpu'")
    model.validate()
    if camera is None:
        center, radius = model.bounding_sphere()
        camera = Camera.framing(center, radius, int(size[0]), int(size[1]))
    solid = None
    if shading == "solid":  # Blender's Studio lighting with its Default studio light
        from .core.render.solid_light import default_lighting

        solid = default_lighting()
    options = RenderOptions(shading=shading, base_color=tuple(base_color), solid=solid)
    if backend == "gpu":
        try:
            from .blender.gpu_backend import render_model_gpu  # needs bpy
        except ImportError as exc:
            raise SlimInputError(f"the gpu backend is not available here ({exc})") from None
        return render_model_gpu(model, camera, options, node_ids=node_ids, repeat=None if repeat == 1 else repeat)
    from .core.render.raycast import render_with_stats as raycast_with_stats

    return raycast_with_stats(model, camera, options, node_ids=node_ids, colors=colors)


def render(model: SlimModel, camera=None, size: tuple[int, int] = (512, 512), *, backend: str = "cpu",
           shading: str = defaults.SHADING, base_color=defaults.BASE_COLOR, node_ids=None,
           colors: bool = True) -> dict:
    """Draw `model` into buffers (docs/RENDERING.md; row 0 at the top):
    "mask", "depth", "position", "normal", "color" (H, W, 4), "weight".
    camera: a core.render.Camera, or None to frame the model's bounding
    sphere at `size` (width, height). backend "cpu" is the float64 reference
    ray caster; "gpu" the add-on's GPU passes (needs bpy, works in the
    background). node_ids: draw only these nodes (e.g. a LOD cut). A model
    with node colours (model.colors) is shaded, on the cpu backend, with
    their blend instead of base_color; colors=False draws base_color."""
    return render_with_stats(model, camera, size, backend=backend, shading=shading, base_color=base_color,
                             node_ids=node_ids, colors=colors)[0]


# ------------------------------------------------------------ Blender side
def model_of(obj) -> SlimModel:
    """The validated model a SLIM object carries (SlimFormatError when the
    object is not one, or its data block is damaged)."""
    from .blender import datablock

    return datablock.model_from_object(obj)


def add_to_scene(context, model: SlimModel, name: str, shading: str | None = None):
    """A new SLIM object for `model` in the active collection, selected and
    active; `shading` defaults to the add-on preference. Returns the object."""
    from .blender import scene

    return scene.add_slim_object(context, model, name, shading)


def points_of(context, obj) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """What a fit of a mesh or point-cloud object reads: (points, normals or
    None, triangles or None), evaluated, in the object's own space."""
    from .blender import scene

    return scene.points_of(context, obj)


def fit_object(context, obj, **fit_options) -> SlimModel:
    """fit() on a mesh or point-cloud object's evaluated geometry (object
    space, as the Fit operator does), with its active colour attribute as
    the scan's colours. Adds nothing to the scene."""
    from .blender import scene

    points, normals, faces, colors = scene.scan_arrays_of(context, obj)
    return fit(points, normals=normals, faces=faces, colors=colors, **fit_options)


def add_mesh_to_scene(context, mesh, name: str):
    """A new smooth-shaded mesh object from to_mesh()'s result (its normals
    as custom split normals), selected and active. Returns the object."""
    from .blender import scene

    return scene.add_mesh_object(context, name, mesh.vertices, mesh.faces, mesh.normals)


def render_scene(context, transparent: bool = True, whole_scene: bool = False) -> tuple[np.ndarray, list]:
    """The scene camera's view of the scene's SLIM objects through the GPU
    passes, as the Render Preview operator draws it: an (H, W, 4) float32
    image (row 0 at the top) and (object, stats) per drawn object. With
    whole_scene, the other objects (rendered by Workbench) are composited
    with the SLIM passes by depth."""
    from .blender import scene

    return scene.render_scene_image(context, transparent, whole_scene)
