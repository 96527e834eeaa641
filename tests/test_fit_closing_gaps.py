"""Closed scans give closed surfaces (issue 19): the closing stage
(core/fit/closure.py) runs by default on closed meshes, with a bounded
number of new leaves per round, and never adds a leaf without a surface."""

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.fit import FitOptions, fit_points
from slim_addon.core.fit.constants import GAP_ROUNDS

trimesh = pytest.importorskip("trimesh")


def _bumpy_sphere(subdivisions: int):
    """A closed, non-quadric mesh: an icosphere with a smooth bump field."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = m.vertices * (1 + 0.25 * np.sin(3 * m.vertices[:, [0]]) * np.sin(2 * m.vertices[:, [1]] + 1))
    return np.ascontiguousarray(v), np.ascontiguousarray(m.faces)


def _open(vertices, faces):
    """The same mesh with a hole: the faces around the top removed."""
    top = vertices[faces].mean(axis=1)[:, 2] > 0.7 * vertices[:, 2].max()
    return vertices, faces[~top]


def test_gaps_are_closed_by_default_on_closed_meshes_only():
    v, f = _bumpy_sphere(4)  # fine enough for the tolerance: a quick fit
    ov, of = _open(v, f)
    assert len(of) < len(f)

    def ran(vertices, faces, **kw) -> bool:
        return "gap_leaves" in fit_points(vertices, None, faces, **kw).metadata["fit"]

    assert ran(v, f)  # closed: on by default
    assert not ran(ov, of)  # open: off by default (its cost, docs/FITTING.md)
    assert not ran(v, f, close_mesh_gaps=False)
    assert ran(ov, of, close_mesh_gaps=True)
    assert not ran(v, None)  # a point cloud has no faces to close
    with pytest.raises(SlimInputError, match="close mesh gaps"):
        FitOptions(close_mesh_gaps="yes").check()


def test_closing_a_mesh_far_too_coarse_stays_bounded():
    """162 vertices of a bumpy sphere at 1e-3 of the diagonal: nearly every
    face is a gap and nearly every candidate leaf fails.  The stage tries at
    most GAP_BUDGET x the leaves per round (it took 120 s without), and a
    failed candidate (no point in its support: no surface) is never added
    (it made the model invalid)."""
    v, f = _bumpy_sphere(2)
    model = fit_points(v, None, f)
    fit = model.metadata["fit"]
    leaves_before = int(model.is_leaf.sum()) - fit["gap_leaves"]
    assert fit["gaps_left"] > 10 * leaves_before  # thousands of gap samples ...
    # ... few leaves tried: GAP_BUDGET (half) x the leaves per round; the
    # bound is one per leaf and round, not the constant (which could break)
    assert 0 < fit["gap_candidates"] <= GAP_ROUNDS * leaves_before
    assert fit["gap_leaves"] <= fit["gap_candidates"]
    model.validate()
    assert np.all(np.any(model.coeffs[model.is_leaf][:, 1:] != 0, axis=1))
