"""Affine maps applied to SLIM models exactly (pure numpy, no bpy).

Used by the world-coordinate export and by Apply Transform on a SLIM
object. A similarity (uniform scale, rotation, mirror, translation) maps
every support sphere to a sphere, so it is exact: centres move, radii scale
and each local polynomial is composed with the rotation. Other linear maps
turn supports into ellipsoids: each node's zero set can still be carried
over exactly, inside a sphere grown to contain the ellipsoid.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import SlimInputError
from ..core.model import SlimModel
from ..core.model.polynomial import N_COEFFS, monomial_basis

# Sample points for re-expressing a cubic after a linear change of variables:
# 64 points of a 4^3 grid are unisolvent for the 20 monomials and well
# conditioned, so coefficients = values @ pinv is exact to rounding.
_GRID = np.stack(np.meshgrid(*[np.array([-1.0, -1 / 3, 1 / 3, 1.0])] * 3, indexing="ij"), -1).reshape(-1, 3)
_GRID_PINV = np.linalg.pinv(monomial_basis(_GRID))
SIMILARITY_TOLERANCE = 1e-5  # Blender matrices are float32


def compose_linear(coeffs: np.ndarray, degrees: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """Coefficients of g(L v) for every node's g, as exact as rounding allows;
    terms above each node's degree are exactly zero."""
    values = coeffs @ monomial_basis(_GRID @ linear.T).T  # (N, 64) = g(L v_k)
    out = values @ _GRID_PINV.T
    for degree, count in N_COEFFS.items():
        out[degrees == degree, count:] = 0.0
    return out


def model_in_world(model: SlimModel, matrix: np.ndarray, enclose: bool = False, name: str = "object") -> SlimModel:
    """The model under the affine map x -> A x + b of a 4x4 world matrix.

    A similarity (uniform scale, rotation, mirror) is exact: centres move,
    radii scale and each local polynomial is composed with the rotation.
    Any other linear part maps support spheres to ellipsoids; with `enclose`
    each node keeps its exact zero set inside a sphere of radius
    sigma_max * r, else SlimInputError says what to do."""
    matrix = np.asarray(matrix, dtype=np.float64)
    linear, offset = matrix[:3, :3], matrix[:3, 3]
    if not np.all(np.isfinite(matrix)) or np.any(matrix[3] != (0, 0, 0, 1)):
        raise SlimInputError(f"'{name}' has a non-affine or non-finite world matrix")
    sigma = np.linalg.svd(linear, compute_uv=False)
    if sigma[-1] <= 1e-12 * max(sigma[0], 1e-300):
        raise SlimInputError(f"'{name}' has zero scale on some axis; nothing to export")
    diag = linear[0, 0]
    if diag > 0 and np.array_equal(linear, np.eye(3) * diag):
        return model.transformed(float(diag), offset)  # keeps coefficients bit for bit
    similarity = sigma[0] - sigma[-1] <= SIMILARITY_TOLERANCE * sigma[0]
    if not similarity and not enclose:
        raise SlimInputError(
            f"'{name}' has non-uniform scale or shear (axis scales "
            f"{', '.join(f'{s:.4g}' for s in sigma)}): SLIM support spheres cannot be transformed exactly. "
            "Export in model coordinates, or choose Non-Uniform Scale > Enclose Supports")
    scale = float(np.mean(sigma)) if similarity else float(sigma[0])
    out = model.copy()
    out.centers = model.centers @ linear.T + offset
    out.radii = model.radii * scale
    out.errors = model.errors * scale
    # u = (x - c) / r and u' = (A x + b - c') / r' give u = (r'/r) A^-1 u'.
    out.coeffs = compose_linear(model.coeffs, model.degrees, scale * np.linalg.inv(linear))
    return out.validate()
