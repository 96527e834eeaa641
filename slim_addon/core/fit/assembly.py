"""Assembly: the node table (normalized frame) becomes a SlimModel in model
units: terms above each node's degree zeroed, non-finite errors cleared,
the fit's facts (tolerance, degrees, dropped points, repairs) in its
metadata, validated."""

from __future__ import annotations

import numpy as np

from ..model import SlimModel
from ..model.polynomial import MONOMIAL_DEGREE, N_MONOMIALS
from .octree import NodeTable
from .options import FitOptions, tolerance_for
from .preparation import FitData


def assemble(data: FitData, nodes: NodeTable, options: FitOptions) -> SlimModel:
    centers = nodes.array("centers").reshape(-1, 3)
    radii = nodes.array("radii").astype(np.float64)
    degrees = nodes.array("degrees").astype(np.int8)
    coeffs = np.concatenate(nodes.coeffs).reshape(-1, N_MONOMIALS)
    # Zero the terms above each node's degree (exactly).
    coeffs = np.where(MONOMIAL_DEGREE[None, :] <= degrees[:, None], coeffs, 0.0)
    # Renormalize so |grad g| ~ 1 on the node's own zero set samples is not
    # needed: fit_nodes already scaled by the mean gradient at its points.
    errors = np.where(np.isfinite(nodes.array("errors")), nodes.array("errors"), 0.0)
    rms = np.where(np.isfinite(nodes.array("rms")), nodes.array("rms"), 0.0)
    parents = nodes.array("parents").astype(np.int64)
    model = SlimModel(centers, radii, degrees, coeffs, parents, errors, data.oriented, {})
    model = model.transformed(data.scale, data.offset)
    leaf = model.is_leaf
    over = int(np.sum(errors[leaf] > data.tol * 1.000001))
    model.metadata = {
        "source": data.info.get("source", ""),
        "fit": {
            "tolerance": tolerance_for(options, data.diag),
            "tolerance_option": options.tolerance,
            "relative": options.relative,
            "max_degree": options.max_degree,
            "diag": data.diag,
            "input_points": data.info["input_points"],
            "points_used": int(len(data.points)),
            "dropped": data.info["dropped"],
            "normals": data.info["normals"],
            "leaves_over_tolerance": over,
            "rms_errors_of_leaves": float(np.sqrt(np.mean((rms[leaf] * data.scale) ** 2))) if leaf.any() else 0.0,
            "degree_histogram": {str(d): int(np.sum(degrees[leaf] == d)) for d in (1, 2, 3)},
            "shrunk_leaves": int(data.info.get("shrunk_leaves", 0)),
            "worst_leaf": worst_leaf(model, leaf),
            **{k: data.info[k] for k in ("normals_flipped", "normals_reoriented", "normal_components",
                                         "leaves_off_data", "patched_points", "gap_leaves", "gap_candidates",
                                         "gaps_left", "gap_seconds", "outliers") if k in data.info},
        },
    }
    model.validate()
    return model


def worst_leaf(model: SlimModel, leaf: np.ndarray) -> dict | None:
    """The leaf with the largest fit error (the first-order distance of its
    own points to its zero set along their normals, model units) and where
    it is: the fit's own worst place, known without measuring the rendered
    surface (metrics.summarize(d, points)["worst"] measures that)."""
    ids = np.flatnonzero(leaf)
    if ids.size == 0:
        return None
    i = int(ids[np.argmax(model.errors[ids])])
    return {"node": i, "error": float(model.errors[i]), "centre": [float(v) for v in model.centers[i]],
            "radius": float(model.radii[i])}
