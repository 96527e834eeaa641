"""The SLIM model: nodes with support spheres and low-degree polynomials in
local, radius-scaled coordinates (slim_model), and those polynomials'
monomial basis, values and gradients (polynomial)."""

from .polynomial import N_COEFFS, N_MONOMIALS
from .slim_model import SlimModel

__all__ = ["N_COEFFS", "N_MONOMIALS", "SlimModel"]
