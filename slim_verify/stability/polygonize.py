"""Stage "polygonize": thin sheets, near-touching parts and singular points
on lattice corners, vertices against the true surface, topology checked."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_MONOMIALS

from .. import shapes
from .base import Bound, Check, Env, Measurement, StabilityCase
from .metrics import angle_deg
from .models import _concatenate, quadric_nodes, unit_sphere
from .truth import QuadricSurface


def _anchor_node(corner: float) -> SlimModel:
    """A node with no surface in its support (g = 1 + 0.1 x) whose support
    box starts at `corner` - 0.25: it pins the polygonizer's lattice origin
    (bounds - 2 h) to a chosen grid."""
    coeffs = np.zeros((1, N_MONOMIALS))
    coeffs[0, 0], coeffs[0, 1] = 1.0, 0.1
    return SlimModel(np.full((1, 3), corner + 0.25), [0.25], [1], coeffs)


def measure_mesh(model_or_field, resolution, distance, normals=None, relative: bool = False,
                 exclude=None) -> Measurement:
    """Polygonize, then: vertices against the true surface (`distance`(v) /
    diagonal of the mesh), normals against `normals`(v) where given
    (vertices where `exclude`(v) is True are left out of both), topology
    and the smallest triangle area in cell areas."""
    from slim_addon.core.mesh.polygonize import polygonize

    mesh = polygonize(model_or_field, resolution, relative=relative)
    v, f = mesh.vertices, mesh.faces
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    keep = np.ones(len(v), dtype=bool) if exclude is None else ~exclude(v)
    m = Measurement(covered=len(v), nan_count=int(np.count_nonzero(~np.isfinite(v)))
                    + int(np.count_nonzero(~np.isfinite(mesh.normals))))
    m.distance_worst = float(np.max(distance(v[keep]))) / diag
    if normals is not None:
        m.normal_worst = float(np.max(angle_deg(mesh.normals[keep], normals(v[keep]))))
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    m.extra.update(mesh.topology())
    m.extra["min_area"] = float(area.min() / mesh.cell_size ** 2)
    m.extra["faces"] = int(len(f))
    return m


def _mesh_checks(watertight: bool, components: int | None = None, min_area: float | None = 1e-4):
    checks = [Check("nonmanifold_edges", "==", 0), Check("degenerate_faces", "==", 0),
              Check("winding_consistent", "==", True)]
    if watertight:
        checks.append(Check("watertight", "==", True))
    if components is not None:
        checks.append(Check("components", "==", components))
    if min_area is not None:
        checks.append(Check("min_area", ">=", min_area))
    return tuple(checks)


@lru_cache(maxsize=None)
def _thin_ellipsoid(thickness: float) -> SlimModel:
    m = shapes.ellipsoid(axes=(1.0, 1.0, thickness / 2), n_nodes=600, levels=1)
    return m.subset(m.is_leaf)


def _thin_sheet_case(thickness: float) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        shape = shapes.Ellipsoid(axes=(1.0, 1.0, thickness / 2))
        return measure_mesh(_thin_ellipsoid(thickness), 1 / 128, shape.distance,
                            lambda v: shape.normal_at(shape.closest_point(v)), relative=True)

    cells = thickness / 0.0251  # the lattice edge: 1/128 of the supports' diagonal (measured)
    # Normals against Ellipsoid.closest_point (bisection, ~1e-5 degrees).
    bound = Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(True, 1, min_area=1e-12))
    if cells < 1:
        # No lattice plane need fall inside the sheet: then no corner is
        # inside and the polygonizer must say so (or mesh it exactly).
        bound = Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False, min_area=1e-12),
                      accept_error="crosses no lattice cell")
    return StabilityCase(f"polygonize: thin sheet, {cells:.2g} cells thick", "polygonize",
                         f"exact ellipsoid 2 x 2 x {thickness:g}, cells 1/128 of the diagonal", bound, measure)


TOUCHING_CELL = 0.046  # the lattice edge of two unit spheres' mesh at 1/128 (measured: gap_cells)


def _touching_case(gap: float) -> StabilityCase:
    def measure(env: Env, bound: Bound) -> Measurement:
        from slim_addon.core.mesh.field import SlimField
        from slim_addon.core.mesh.polygonize import polygonize, zero_set_distance

        unit = unit_sphere(600)
        reach = 2.0 * float(unit.radii.max())  # nodes of one sphere blend into the other within it
        c = np.array([1.0 + gap / 2, 0.0, 0.0])
        model = _concatenate(unit.transformed(1.0, -c), unit.transformed(1.0, c))

        def distance(v):
            return np.minimum(np.abs(np.linalg.norm(v + c, axis=1) - 1), np.abs(np.linalg.norm(v - c, axis=1) - 1))

        m = measure_mesh(model, 1 / 128, distance, relative=True,
                         exclude=lambda v: np.linalg.norm(v, axis=1) < reach)
        fld = SlimField(model)
        mesh = polygonize(fld, 1 / 128, relative=True)
        m.extra["f_distance"] = float(np.max(zero_set_distance(fld, mesh.vertices))) / mesh.cell_size
        m.extra["gap_cells"] = gap / mesh.cell_size
        return m

    cells = gap / TOUCHING_CELL
    # A gap narrower than a cell holds no lattice corner, so the lattice
    # cannot see it: the edges across it join the parts. Claimed, measured,
    # and listed as open rather than passed.
    finding = ("parts closer than a lattice cell are meshed as one: no corner falls in the gap"
               if cells < 1 else "")
    return StabilityCase(f"polygonize: near-touching parts, {cells:.2g} cells apart", "polygonize",
                         f"two exact unit spheres {gap:g} apart (cells {TOUCHING_CELL:g}): vertices on f = 0, "
                         "two closed parts",
                         Bound(distance=1e-10, checks=_mesh_checks(True, components=2)
                               + (Check("f_distance", "<=", 1e-9),), info=("gap_cells",)),
                         measure, open_finding=finding)


def _saddle_case() -> StabilityCase:
    h = 0.0625

    def measure(env: Env, bound: Bound) -> Measurement:
        surface = QuadricSurface(np.diag([1.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0]), 0.0)
        g = np.arange(-0.75, 0.76, 0.125)
        x, y = (a.ravel() for a in np.meshgrid(g, g))
        nodes = quadric_nodes(surface, np.stack([x, y, x * x - y * y], axis=1), 0.25)
        model = _concatenate(nodes, _anchor_node(-2.25))  # lattice origin -2.375 = -38 h: 0 is a lattice point
        return measure_mesh(model, h, surface.distance, surface.normals)

    return StabilityCase("polygonize: saddle point on a lattice point", "polygonize",
                         "z = x^2 - y^2 with its saddle exactly on a lattice corner (h = 1/16)",
                         Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False)), measure)


def _cone_case() -> StabilityCase:
    h = 0.0625

    def measure(env: Env, bound: Bound) -> Measurement:
        surface = QuadricSurface(np.diag([1.0, 1.0, -1.0]), np.zeros(3), 0.0)
        pts = [np.zeros(3)]
        for rho in np.arange(0.125, 0.76, 0.125):
            n = int(math.ceil(2 * math.pi * rho / 0.125))
            th = np.arange(n) * 2 * math.pi / n
            for sz in (1.0, -1.0):
                pts += list(np.stack([rho * np.cos(th), rho * np.sin(th), np.full(n, sz * rho)], axis=1))
        model = _concatenate(quadric_nodes(surface, np.array(pts), 0.25), _anchor_node(-2.25))

        def distance(v):
            return np.abs(np.linalg.norm(v[:, :2], axis=1) - np.abs(v[:, 2])) / math.sqrt(2)

        near_apex = lambda v: np.linalg.norm(v, axis=1) < 2 * h  # noqa: E731  (no normal at the apex)
        m = measure_mesh(model, h, distance)
        m.normal_worst = measure_mesh(model, h, distance, surface.normals, exclude=near_apex).normal_worst
        return m

    # grad f = 0 at the apex: f there is rounding noise (0/0 in each node's
    # distance), several lattice edges put a vertex within 1e-13 of it and
    # their triangles have ~1e-13 cell areas: measured, not ruled out.
    return StabilityCase("polygonize: cone apex on a lattice point", "polygonize",
                         "x^2 + y^2 = z^2, the apex (grad f = 0) exactly on a lattice corner",
                         Bound(distance=1e-10, normal_deg=1e-4, checks=_mesh_checks(False, 2, min_area=None),
                               info=("min_area",)),
                         measure)


def _polygonize_cases() -> list[StabilityCase]:
    return [_thin_sheet_case(0.04), _thin_sheet_case(0.004), _touching_case(1e-6), _touching_case(0.1),
            _saddle_case(), _cone_case()]
