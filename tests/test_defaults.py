"""Every user-facing default once: the CLI's arguments, the scripting API's
keywords and the core's option classes all give core/defaults.py's values.
(The Blender properties and preferences: tests/bpy_inprocess/
test_inprocess_defaults.py, read through bpy's RNA.)"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from slim_addon import api
from slim_addon.cli import cmd_fit, cmd_polygonize
from slim_addon.cli.main import build_parser
from slim_addon.core import defaults
from slim_addon.core.fit import FitOptions
from slim_addon.core.lod import LodSettings
from slim_addon.core.mesh.polygonize import cell_size_for
from slim_addon.core.render import RenderOptions
from slim_verify.blender_runner import REPO


def parse(*argv):
    return build_parser().parse_args(list(argv))


def keyword_defaults(function) -> dict:
    return {name: p.default for name, p in inspect.signature(function).parameters.items()
            if p.default is not inspect.Parameter.empty}


def test_fit_defaults():
    options = FitOptions()
    assert (options.tolerance, options.relative, options.max_degree) == (
        defaults.FIT_TOLERANCE, True, defaults.FIT_MAX_DEGREE)
    args = parse("fit", "scan.ply", "-o", "model.slim")
    assert cmd_fit.fit_arguments(args) == {"tolerance": defaults.FIT_TOLERANCE, "relative": True,
                                           "max_degree": defaults.FIT_MAX_DEGREE}
    given = cmd_fit.fit_arguments(parse("fit", "scan.ply", "-o", "model.slim", "--tolerance", "0.5"))
    assert given["tolerance"] == 0.5 and given["relative"] is False  # model units when given
    fit = keyword_defaults(api.fit)
    assert (fit["tolerance"], fit["relative"], fit["max_degree"]) == (
        defaults.FIT_TOLERANCE, True, defaults.FIT_MAX_DEGREE)


def test_mesh_resolution_defaults():
    args = parse("polygonize", "model.slim", "-o", "mesh.ply")
    assert cmd_polygonize.mesh_arguments(args) == {"resolution": defaults.MESH_RESOLUTION, "relative": True,
                                                   "adaptive": False, "tolerance": None}
    to_mesh = keyword_defaults(api.to_mesh)
    assert (to_mesh["resolution"], to_mesh["relative"]) == (defaults.MESH_RESOLUTION, True)
    # The polygonizer's own default cell (resolution=None) is the same fraction of the diagonal.
    model = api.load(REPO / "sample_models" / "sphere.slim")
    relative = cell_size_for(model, defaults.MESH_RESOLUTION, relative=True)
    assert cell_size_for(model) == pytest.approx(relative, rel=1e-12)


def test_shading_and_colour_defaults():
    options = RenderOptions()
    assert options.shading == defaults.SHADING
    assert tuple(options.base_color) == tuple(defaults.BASE_COLOR)
    assert parse("render", "model.slim", "-o", "image.png").shading == defaults.SHADING
    render = keyword_defaults(api.render)
    assert render["shading"] == defaults.SHADING and tuple(render["base_color"]) == tuple(defaults.BASE_COLOR)
    assert keyword_defaults(api.render_with_stats)["shading"] == defaults.SHADING


def test_lod_threshold_defaults():
    assert LodSettings(mode="error").threshold == defaults.LOD_ERROR_PIXELS
    assert LodSettings(mode="radius").threshold == defaults.LOD_RADIUS_PIXELS
    args = parse("render", "model.slim", "-o", "image.png", "--lod")
    assert args.lod_pixels is None and args.lod_mode == "error"  # LodSettings' default then


def test_the_defaults_are_sane():
    assert 0 < defaults.FIT_TOLERANCE < 0.5 and defaults.FIT_MAX_DEGREE in (1, 2, 3)
    assert 0 < defaults.MESH_RESOLUTION < 1
    assert defaults.SHADING in ("studio", "normal")
    assert np.all((np.asarray(defaults.BASE_COLOR) >= 0) & (np.asarray(defaults.BASE_COLOR) <= 1))
    assert defaults.LOD_ERROR_PIXELS > 0 and defaults.LOD_RADIUS_PIXELS > 0
