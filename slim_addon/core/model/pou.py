"""The partition-of-unity weight that blends a SLIM model's nodes (the
paper's w_i = (1 - rho_i^2)^2, rho_i = |x - c_i| / r_i; docs/RENDERING.md):
C1, and zero with its derivative on the support's sphere. Its one owner on
the CPU side; gpu_shaders/slim_pass2_frag.glsl writes the same expression.

Callers that already hold 1 - rho^2 in a cancellation-free form (the ray
caster's (1 - q) - s^2 along a ray) pass that (`pou_weight_from`).
"""

from __future__ import annotations

import numpy as np


def pou_weight_from(one_minus: np.ndarray) -> np.ndarray:
    """The weight for 1 - rho^2 given: (1 - rho^2)^2 inside the support, 0 outside."""
    one_minus = np.asarray(one_minus, dtype=np.float64)
    return np.where(one_minus > 0, one_minus * one_minus, 0.0)


def pou_weight(rho2: np.ndarray) -> np.ndarray:
    """The weight at squared relative distance rho^2."""
    return pou_weight_from(1.0 - np.asarray(rho2, dtype=np.float64))


def pou_weight_gradient(one_minus: np.ndarray, u: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """d/dx of the weight inside the support: -4 (1 - rho^2) u / r, u = (x - c) / r."""
    return (-4.0 * np.where(one_minus > 0, one_minus, 0.0) / radius)[:, None] * u
